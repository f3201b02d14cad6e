"""Per method of a bench run folder: pairs, failures, the slowest and the median pair time
(the method's own time: `method=` for external programs, else the whole `seconds`).

    python3 reports/bench-baselines/pair_times.py RUN/all-20-every-1
"""
import csv
import statistics
import sys
from pathlib import Path


def own_seconds(row):
    stages = dict(kv.split("=", 1) for kv in row["stages"].split(";") if "=" in kv)
    return float(stages.get("method", row["seconds"]))


def main(proto_dir):
    runs = Path(proto_dir) / "runs"
    errors = list(csv.DictReader(open(Path(proto_dir) / "errors.csv")))
    print("| method | pairs | failed | slowest pair (s) | median pair (s) |")
    print("|---|---:|---:|---:|---:|")
    for timings in sorted(runs.glob("*.timings.csv")):
        method = timings.name[: -len(".timings.csv")]
        t = [own_seconds(r) for r in csv.DictReader(open(timings))]
        rows = [e for e in errors if e["method"] == method]
        failed = sum(e["status"] != "ok" for e in rows)
        print(f"| {method} | {len(rows)} | {failed} | {max(t):.2f} | {statistics.median(t):.2f} |")


if __name__ == "__main__":
    main(sys.argv[1])
