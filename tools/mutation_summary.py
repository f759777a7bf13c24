"""Summarise a mutmut run (tools/mutation.sh): counts by status and by function, every survivor with its diff.

A survivor that only changes the text of a string (mutmut's "XX...XX" wrap and case changes) is counted apart: the
tests check the clause an error names (SPEC 9.1), not the wording of its message.
"""
from __future__ import annotations

import collections
import re
import sys
import warnings


def _diffs(names: list[str]) -> dict[str, list[str]]:
    """The changed lines of each mutant (what `mutmut show` prints), in this process: mutmut's own reader, run in the
    mutation folder (the current directory)."""
    warnings.simplefilter("ignore")
    from mutmut.mutation.data import SourceFileMutationData
    from mutmut.mutation.diff_apply import get_diff_for_mutant
    from mutmut.utils.file_utils import walk_mutatable_files

    where = {}
    for path in walk_mutatable_files():
        m = SourceFileMutationData(path=path)
        m.load()
        where.update(dict.fromkeys(m.exit_code_by_key, path))
    out = {}
    for name in names:
        diff = get_diff_for_mutant(name, path=where[name])
        out[name] = [line for line in diff.splitlines() if re.match(r"^[-+](?![-+])", line)]
    return out


def _text_only(diff: list[str]) -> bool:
    old = [d[1:] for d in diff if d.startswith("-")]
    new = [d[1:] for d in diff if d.startswith("+")]
    if len(old) != 1 or len(new) != 1:
        return False
    a, b = old[0], new[0]
    strip = lambda s: re.sub(r"(f?)\"[^\"]*\"|'[^']*'", "S", s)  # noqa: E731  every string literal the same
    return strip(a) == strip(b) and ("XX" in b or a.lower() == b.lower())


def main() -> None:
    results, seconds = sys.argv[1], int(sys.argv[2])
    status = {}
    for line in open(results):
        name, _, st = line.strip().rpartition(": ")
        if name:
            status[name] = st
    counts = collections.Counter(status.values())
    survivors = sorted(n for n, s in status.items() if s == "survived")
    diffs = _diffs(survivors)
    text_only = [n for n in survivors if _text_only(diffs[n])]
    print(f"mutants: {len(status)} in {seconds} s; " + ", ".join(f"{k}: {v}" for k, v in sorted(counts.items())))
    print(f"survived: {len(survivors)} ({len(text_only)} only change a message's text, {len(survivors) - len(text_only)} change behaviour)")
    per_function = collections.Counter(re.sub(r"__mutmut_\d+$", "", n) for n in survivors if n not in text_only)
    print("\nbehaviour-changing survivors by function:")
    for fn, n in per_function.most_common():
        print(f"  {n:4}  {fn}")
    print("\nevery behaviour-changing survivor:")
    for n in survivors:
        if n not in text_only:
            print(f"  {n}")
            for d in diffs[n]:
                print(f"      {d.strip()[:160]}")
    no_tests = sorted(n for n, s in status.items() if s == "no tests")
    if no_tests:
        print(f"\nno test reaches {len(no_tests)} mutants (code run only at import time, or only in a subprocess):")
        for fn, n in collections.Counter(re.sub(r"__mutmut_\d+$", "", m) for m in no_tests).most_common():
            print(f"  {n:4}  {fn}")


if __name__ == "__main__":
    main()
