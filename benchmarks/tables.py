"""Plain-text tables shared by the benchmark scripts (run as ``python benchmarks/NAME.py``)."""

from __future__ import annotations


def print_table(title: str, rows: list[dict[str, str]]) -> None:
    """Right-aligned columns named by the first row's keys."""
    print(f"\n{title}")
    if not rows:
        print("  (nothing to report)")
        return
    keys = list(rows[0])
    width = {k: max(len(k), *(len(r[k]) for r in rows)) for k in keys}
    print("  " + "  ".join(k.rjust(width[k]) for k in keys))
    for r in rows:
        print("  " + "  ".join(r[k].rjust(width[k]) for k in keys))
