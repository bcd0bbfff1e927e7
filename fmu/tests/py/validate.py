"""fmpy's validation of an FMU reports no problems.

    python validate.py FMU

Runs fmpy.validation.validate_fmu (what `fmpy validate FMU` prints) and exits
non-zero listing the problems, if any.
"""

import os
import sys

from fmpy import read_model_description
from fmpy.validation import validate_fmu


def main():
    if len(sys.argv) != 2:
        print("usage: validate.py FMU", file=sys.stderr)
        sys.exit(2)
    path = sys.argv[1]
    if not os.path.exists(path):
        print(f"validate.py: FAIL: no FMU at {path}", file=sys.stderr)
        sys.exit(1)
    problems = validate_fmu(path)
    if problems:
        print(f"validate.py: FAIL: fmpy found {len(problems)} problem(s) in {path}:", file=sys.stderr)
        for p in problems:
            print(f"  {p}", file=sys.stderr)
        sys.exit(1)
    md = read_model_description(path)
    n = len(md.modelVariables)
    print(f"validate.py: OK: {path}: no problems (FMI {md.fmiVersion}, {n} variables, GUID {md.guid})")


if __name__ == "__main__":
    main()
