"""bench's external-method protocol (bench/src/external.rs) for the reference scripts,
in both of its invocations:

- per pair (`bench --external NAME=COMMAND`, or a whole `bench export` list by hand):
  `SCRIPT ... PAIRS.jsonl OUT.jsonl`, one output line per input line, written at the end;
- worker (`bench --external-worker NAME=COMMAND`, `F2M_PROTOCOL=worker`, no paths): one
  input line at a time on stdin, each answered by one flushed line on stdout, until
  stdin ends.

`register(line)` gets one parsed input line and returns the output fields
(`est_ref_from_src`, or `error`); `serve` adds `pair_id` and `seconds`, the registration
time without start-up. `reseed()` runs before every pair, so that an answer depends on
its pair only, never on which pairs came before it or on the invocation.
"""
import json
import os
import sys
import time


def answer(register, reseed, text):
    line = json.loads(text)
    reseed()
    t0 = time.perf_counter()
    row = register(line)
    return json.dumps({"pair_id": line["pair_id"], **row, "seconds": time.perf_counter() - t0})


def serve(register, reseed, paths, usage):
    if not paths and os.environ.get("F2M_PROTOCOL") == "worker":
        for text in sys.stdin:
            if text.strip():
                sys.stdout.write(answer(register, reseed, text) + "\n")
                sys.stdout.flush()
        return
    if len(paths) != 2:
        sys.exit(usage)
    pairs_path, out_path = paths
    out = [answer(register, reseed, text) for text in open(pairs_path) if text.strip()]
    with open(out_path, "w") as f:
        for o in out:
            f.write(o + "\n")
