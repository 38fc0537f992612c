"""A process that runs ``formation-run`` and ``formation-study`` in-process, job after job, for tests/test_fuzz.py.

Reads one JSON job per line on stdin, ``{"command": "run" | "study", "args": [...]}``, and
answers each with one JSON line on its protocol stream (the stdout it started with):
``{"code": exit code, "stdout": ..., "stderr": ...}``, where ``stderr`` holds what Python
printed and what native code wrote on file descriptor 2 (urdfdom, a C++ abort's message).
A job that kills this process (an abort in native code) or outlasts the parent's patience
is the parent's to report; it starts another worker for the jobs after it.

Its address space is limited (``FORMATION_FUZZ_MEMORY`` bytes, default 6 GiB): a size the
validator let through fails here with an allocation error, not by taking the machine's memory.
"""

from __future__ import annotations

import io
import json
import os
import resource
import sys
import tempfile


def main() -> None:
    limit = int(os.environ.get("FORMATION_FUZZ_MEMORY", str(6 << 30)))
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    protocol = os.fdopen(os.dup(1), "w", encoding="utf-8")
    from formation.cli import main as run_main
    from formation.study.cli import main as study_main

    commands = {"run": run_main, "study": study_main}
    for line in sys.stdin:
        job = json.loads(line)
        with tempfile.TemporaryFile() as native:
            saved = os.dup(1), os.dup(2)
            os.dup2(native.fileno(), 1)
            os.dup2(native.fileno(), 2)
            out, err = io.StringIO(), io.StringIO()
            sys.stdout, sys.stderr = out, err
            try:
                code = commands[job["command"]](job["args"])
            except BaseException as error:  # what main() let out: reported, the worker goes on
                code = f"raised {type(error).__name__}: {error}"
            finally:
                sys.stdout, sys.stderr = sys.__stdout__, sys.__stderr__
                os.dup2(saved[0], 1)
                os.dup2(saved[1], 2)
                os.close(saved[0])
                os.close(saved[1])
            native.seek(0)
            logged = native.read().decode("utf-8", errors="replace")
        protocol.write(json.dumps({"code": code, "stdout": out.getvalue(), "stderr": err.getvalue() + logged}) + "\n")
        protocol.flush()


if __name__ == "__main__":
    main()
