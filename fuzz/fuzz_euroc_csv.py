"""Fuzz target: EuRoC CSV tables (chimera.io.csv_table)."""

import atheris
from harness import fuzz

with atheris.instrument_imports(include=["chimera"]):
    from chimera.io.csv_table import read_numeric_csv

if __name__ == "__main__":
    fuzz(lambda p: read_numeric_csv(p, (17, 8, 7), "any EuRoC table"), ".csv")
