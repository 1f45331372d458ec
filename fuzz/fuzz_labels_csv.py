"""Fuzz target: semantics/labels.csv (chimera.io.euroc.read_labels_csv)."""

import atheris
from harness import fuzz

with atheris.instrument_imports(include=["chimera"]):
    from chimera.io.euroc import read_labels_csv

if __name__ == "__main__":
    fuzz(read_labels_csv, ".csv")
