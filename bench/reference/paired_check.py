"""Recomputes scripts/paired_table.py's paired comparisons of an ablation folder
independently (its own reading of every errors.csv, scipy's exact binomial test for the
McNemar p-value) and checks OUT/paired.csv against them, row by row.

    python bench/reference/paired_check.py OUT
"""
import csv
import glob
import os
import sys

from scipy.stats import binomtest


def main():
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    out = sys.argv[1]
    with open(os.path.join(out, "paired.csv"), newline="") as f:
        claimed = list(csv.DictReader(f))
    if not claimed:
        sys.exit(f"{out}/paired.csv has no rows")
    within = {}
    for path in glob.glob(os.path.join(out, "bench", "*", "*", "errors.csv")):
        table = os.path.basename(os.path.dirname(os.path.dirname(path)))
        with open(path, newline="") as f:
            for r in csv.DictReader(f):
                hit = r["status"] == "ok" and float(r["rre_deg"]) < 5.0
                within.setdefault((table, r["method"]), {})[r["pair_id"]] = hit
    for row in claimed:
        a = within[(row["table"], row["first"])]
        b = within[(row["table"], row["second"])]
        only_a = sum(a[p] and not b[p] for p in a)
        only_b = sum(b[p] and not a[p] for p in a)
        n = only_a + only_b
        p = binomtest(only_a, n, 0.5).pvalue if n else 1.0
        want = [len(a), sum(a.values()), sum(b.values()), only_a, only_b]
        got = [int(row[k]) for k in ("pairs", "first within 5 deg", "second within 5 deg", "only first", "only second")]
        if want != got or abs(p - float(row["McNemar p"])) > 1e-6:
            sys.exit(f"{row['table']} {row['first']} vs {row['second']}: paired.csv says {got}, "
                     f"p {row['McNemar p']}; recomputed {want}, p {p:.6f}")
    print(f"{len(claimed)} paired comparisons of {out} agree with the independent recomputation")


if __name__ == "__main__":
    main()
