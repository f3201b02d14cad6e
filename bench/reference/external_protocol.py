"""bench's external-method protocol (bench/src/external/mod.rs) for the reference scripts,
in both of its invocations:

- per pair (`bench --external NAME=COMMAND`, or a whole `bench export` list by hand):
  `SCRIPT ... PAIRS.jsonl OUT.jsonl`, one output line per input line, written at the end;
- worker (`bench --external-worker NAME=COMMAND`, `F2M_PROTOCOL=worker`, no paths): one
  input line at a time on stdin, each answered by one flushed line on stdout, until
  stdin ends; anything else written to stdout goes to stderr instead.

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


def answers_only_on_stdout():
    """A private handle on standard output for the answers, with file descriptor 1 (and
    Python's sys.stdout) pointed at standard error: whatever else prints, a library's
    C++ console output included, lands in the log, never among the answers."""
    answers = os.fdopen(os.dup(1), "w")
    sys.stdout.flush()
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    return answers


def serve(register, reseed, paths, usage):
    if not paths and os.environ.get("F2M_PROTOCOL") == "worker":
        answers = answers_only_on_stdout()
        for text in sys.stdin:
            if text.strip():
                answers.write(answer(register, reseed, text) + "\n")
                answers.flush()
        return
    if len(paths) != 2:
        sys.exit(usage)
    pairs_path, out_path = paths
    out = [answer(register, reseed, text) for text in open(pairs_path) if text.strip()]
    with open(out_path, "w") as f:
        for o in out:
            f.write(o + "\n")
