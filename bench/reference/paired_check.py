"""Recomputes scripts/paired_table.py's paired comparisons of an ablation folder
independently and checks OUT/paired.csv against them: its own reading of every
errors.csv (a pair is registered when it is ok with a rotation error of at most 5 deg),
each method's count of registered pairs against the bench's own rotation accuracy at
5 deg in table_all.csv, scipy's exact binomial test for the McNemar p-value, and one row
for every bench table and comparison.

    python bench/reference/paired_check.py OUT
"""
import csv
import glob
import os
import sys

from scipy.stats import binomtest

COMPARISONS = {
    ("f2m-frame-to-model", "f2m-warmup-only"),
    ("f2m-frame-to-frame", "f2m-warmup-only"),
    ("f2m-frame-to-model", "f2m-frame-to-frame"),
    ("f2m-frame-to-model-no-warmup", "f2m-frame-to-frame-no-warmup"),
}


def main():
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    out = sys.argv[1]
    with open(os.path.join(out, "paired.csv"), newline="") as f:
        claimed = list(csv.DictReader(f))
    within = {}
    tables = set()
    for path in glob.glob(os.path.join(out, "bench", "*", "*", "errors.csv")):
        table = os.path.basename(os.path.dirname(os.path.dirname(path)))
        if table in tables:
            sys.exit(f"{table}: more than one errors.csv")
        tables.add(table)
        with open(path, newline="") as f:
            for r in csv.DictReader(f):
                hit = r["status"] == "ok" and float(r["rre_deg"]) <= 5.0
                within.setdefault((table, r["method"]), {})[r["pair_id"]] = hit
        with open(os.path.join(os.path.dirname(path), "table_all.csv"), newline="") as f:
            for r in csv.DictReader(f):
                if r["split"] == "all" and r["metric"] == "rre_deg" and (table, r["method"]) in within:
                    assert float(r["threshold_1"]) == 5.0, r
                    registered = sum(within[(table, r["method"])].values())
                    bench = float(r["acc_1"]) * int(r["pairs"]) / 100.0
                    if abs(registered - bench) > 1e-6:
                        sys.exit(f"{table} {r['method']}: {registered} pairs within 5 deg in errors.csv, "
                                 f"table_all.csv's accuracy says {bench}")
    want_rows = {(t, a, b) for t in tables for a, b in COMPARISONS}
    got_rows = {(r["table"], r["first"], r["second"]) for r in claimed}
    if want_rows != got_rows or len(claimed) != len(got_rows):
        sys.exit(f"paired.csv rows: missing {sorted(want_rows - got_rows)}, unexpected "
                 f"{sorted(got_rows - want_rows)}, {len(claimed)} rows for {len(got_rows)} comparisons")
    for row in claimed:
        a = within[(row["table"], row["first"])]
        b = within[(row["table"], row["second"])]
        if set(a) != set(b):
            sys.exit(f"{row['table']}: {row['first']} and {row['second']} have different pairs")
        only_a = sum(a[p] and not b[p] for p in a)
        only_b = sum(b[p] and not a[p] for p in a)
        n = only_a + only_b
        p = binomtest(only_a, n, 0.5).pvalue if n else 1.0
        want = [len(a), sum(a.values()), sum(b.values()), only_a, only_b]
        got = [int(row[k]) for k in ("pairs", "first within 5 deg", "second within 5 deg", "only first", "only second")]
        if want != got or abs(p - float(row["McNemar p"])) > 1e-6:
            sys.exit(f"{row['table']} {row['first']} vs {row['second']}: paired.csv says {got}, "
                     f"p {row['McNemar p']}; recomputed {want}, p {p:.6f}")
    print(f"{len(claimed)} paired comparisons of {out} agree with the independent recomputation "
          f"and with the bench's accuracies")


if __name__ == "__main__":
    main()
