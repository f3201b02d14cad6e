#!/usr/bin/env python3
"""Paired comparisons of an ablation's methods on the same pairs: is a difference in
rotation accuracy more than the pairs it rests on?

For every bench table of a finished scripts/ablation.sh folder
(OUT/bench/<dataset>-<spacing>/<protocol>/errors.csv, one row per method and pair) and
every comparison below, counts the pairs that only the first method registers within
5 deg, those that only the second does, and gives the exact two-sided McNemar p-value
(the binomial test of the discordant pairs at 1/2). A pair is registered when its
rotation error is at most 5 deg, and a failed pair is a miss, as in the bench's
accuracies. Writes OUT/paired.md and OUT/paired.csv; standard library only. Fails,
naming the file (and line), when a table, a method, a pair or a column is missing.

    scripts/paired_table.py OUT
"""

import argparse
import csv
import datetime
import io
import os
import shlex
import sys
from math import comb

from ablation_table import revision

THRESHOLD_DEG = 5.0
# (first, second) bench method names: each checkpoint fine-tuned from the warm-up against
# warm-up only, and frame-to-model against frame-to-frame, with and without warm-up.
COMPARISONS = [
    ("f2m-frame-to-model", "f2m-warmup-only"),
    ("f2m-frame-to-frame", "f2m-warmup-only"),
    ("f2m-frame-to-model", "f2m-frame-to-frame"),
    ("f2m-frame-to-model-no-warmup", "f2m-frame-to-frame-no-warmup"),
]


def fail(msg):
    sys.exit(f"paired_table.py: {msg}")


def mcnemar_exact(only_first, only_second):
    """Two-sided exact McNemar p-value: twice the smaller binomial tail at 1/2, at most 1."""
    n = only_first + only_second
    if n == 0:
        return 1.0
    k = min(only_first, only_second)
    tail = sum(comb(n, i) for i in range(k + 1)) / 2**n
    return min(1.0, 2.0 * tail)


def hits(path):
    """{method: {pair_id: within THRESHOLD_DEG}} of one errors.csv."""
    out = {}
    with open(path, newline="") as f:
        for line, r in enumerate(csv.DictReader(f), start=2):
            try:
                method, pair = r["method"], r["pair_id"]
                ok = r["status"] == "ok" and float(r["rre_deg"]) <= THRESHOLD_DEG
            except (KeyError, TypeError, ValueError) as e:
                fail(f"{path}:{line}: no usable method / pair_id / status / rre_deg ({e!r})")
            if pair in out.setdefault(method, {}):
                fail(f"{path}:{line}: a second row for {method} on {pair}")
            out[method][pair] = ok
    return out


def tables(out):
    """(table folder name, its one errors.csv) of every bench table under OUT/bench, sorted."""
    found = []
    bench = os.path.join(out, "bench")
    if not os.path.isdir(bench):
        fail(f"{bench}: no bench folder")
    for name in sorted(os.listdir(bench)):
        folder = os.path.join(bench, name)
        if not os.path.isdir(folder):
            continue
        paths = sorted(os.path.join(root, "errors.csv") for root, _, files in os.walk(folder) if "errors.csv" in files)
        if len(paths) != 1:
            fail(f"{folder}: expected one errors.csv, found {len(paths)}")
        found.append((name, paths[0]))
    if not found:
        fail(f"{bench}: no bench tables")
    return found


def write_atomic(path, text):
    """Writes text to path through a synced temporary file in the same folder."""
    tmp = os.path.join(os.path.dirname(path), f".{os.path.basename(path)}.tmp")
    try:
        with open(tmp, "w", newline="") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out", help="a finished scripts/ablation.sh folder")
    a = ap.parse_args()

    header = ["table", "first", "second", "pairs", "first within 5 deg", "second within 5 deg",
              "only first", "only second", "McNemar p"]
    rows = []
    for name, path in tables(a.out):
        h = hits(path)
        for first, second in COMPARISONS:
            for m in (first, second):
                if m not in h:
                    fail(f"{path}: no rows for method {m}")
            if set(h[first]) != set(h[second]):
                fail(f"{path}: {first} and {second} were run on different pairs")
            pairs = sorted(h[first])
            only_first = sum(1 for p in pairs if h[first][p] and not h[second][p])
            only_second = sum(1 for p in pairs if h[second][p] and not h[first][p])
            rows.append([name, first, second, len(pairs), sum(h[first][p] for p in pairs),
                         sum(h[second][p] for p in pairs), only_first, only_second,
                         mcnemar_exact(only_first, only_second)])

    command = shlex.join(["scripts/paired_table.py", a.out])
    stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M")
    md = ["# Paired comparisons at 5 deg (same pairs, exact McNemar test)", "",
          f"Revision {revision()}, {stamp} UTC: `{command}`. For each bench table, the pairs "
          "that only the first method registers within 5 deg, those that only the second "
          "does, and the two-sided exact McNemar p-value of that split (failed pairs are "
          "misses). The p-value depends on the split pairs only: p < 0.05 needs a split "
          "of at least 6-0, 8-1, 10-2 or 12-3.", "",
          "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for r in rows:
        md.append("| " + " | ".join(str(x) for x in r[:8]) + f" | {r[8]:.3f} |")
    write_atomic(os.path.join(a.out, "paired.md"), "\n".join(md) + "\n")
    table = io.StringIO()
    w = csv.writer(table)
    w.writerow(header)
    w.writerows(r[:8] + [f"{r[8]:.6f}"] for r in rows)
    write_atomic(os.path.join(a.out, "paired.csv"), table.getvalue())


if __name__ == "__main__":
    main()
