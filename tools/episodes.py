"""Reading `cofl eval --episodes` files (one JSON object per line), shared by the tools that
compare them (`paired.py`, `grounding_misses.py`, `border_split.py`). Standard library only."""
import json
import sys


def episodes(path, method=None):
    """The episode objects of `path`, in order, those of `method` only when it is given; exits
    with one line naming the file and line on a line that is not JSON."""
    try:
        f = open(path)
    except OSError as err:
        sys.exit(f"{path}: {err.strerror}")
    with f:
        for n, line in enumerate(f, 1):
            line = line.strip()
            if not line:
                continue
            try:
                e = json.loads(line)
            except json.JSONDecodeError as err:
                sys.exit(f"{path}: line {n}: {err}")
            if method is not None and e.get("method") != method:
                continue
            yield n, e
