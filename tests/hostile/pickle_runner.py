"""Load every *.pkl of a folder with the Uni-RLHF label reader and print one JSON line per file.

The hostile-pickle tests run this in a subprocess: a file that crashed the interpreter would end the subprocess
(the last `start` line names it) instead of the test session.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from prefmoe.errors import PrefMoEError
from prefmoe.prefs.safe_pickle import load_array


def main(folder: str) -> int:
    for path in sorted(Path(folder).glob("*.pkl")):
        print(json.dumps({"case": path.stem, "event": "start"}), flush=True)
        try:
            arr = load_array(path)
            outcome = {"outcome": "loaded", "detail": f"{arr.dtype} {arr.shape}"}
        except PrefMoEError as exc:
            outcome = {"outcome": "refused", "detail": str(exc)}
        except Exception as exc:  # noqa: BLE001  (reported to the test, which fails on it)
            outcome = {"outcome": "exception", "detail": f"{type(exc).__name__}: {exc}"[:500]}
        print(json.dumps({"case": path.stem, "event": "end", **outcome}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
