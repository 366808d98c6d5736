"""CI's skip accounting: read a pytest JUnit XML, print every skip with its reason and the
counts, and fail on a skip that the allow-list does not expect.

Usage: python3 .ci/skips.py REPORT.xml ALLOW-LIST.txt [--stage NAME]

The allow-list holds one regular expression per line (matched with re.search against the
skip reason), each with a comment saying why that skip is expected; blank lines and lines
starting with '#' are ignored. Exit status: 0 when every skip is expected, 1 when one is not
(or the report is missing or holds no test), 2 on bad arguments. Only the standard library:
it runs with the system python3, outside the venv.
"""

from __future__ import annotations

import re
import sys
import xml.etree.ElementTree as ET
from collections import Counter
from pathlib import Path


def read_allow_list(path: Path) -> list[tuple[re.Pattern[str], str]]:
    """(pattern, its line) pairs of the allow-list."""
    patterns = []
    for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        text = line.strip()
        if not text or text.startswith("#"):
            continue
        try:
            patterns.append((re.compile(text), f"{path.name}:{number}"))
        except re.error as error:
            raise SystemExit(
                f"{path}:{number}: not a regular expression ({error}): {text}") from None
    return patterns


def read_report(path: Path) -> tuple[Counter[str], list[tuple[str, str]]]:
    """Counts (passed, failed, errors, skipped, xfailed) and the (test, reason) of each skip."""
    root = ET.parse(path).getroot()
    counts: Counter[str] = Counter()
    skips = []
    for case in root.iter("testcase"):
        name = f"{case.get('classname', '')}::{case.get('name', '')}"
        skipped = case.find("skipped")
        if case.find("failure") is not None:
            counts["failed"] += 1
        elif case.find("error") is not None:
            counts["errors"] += 1
        elif skipped is not None and skipped.get("type") == "pytest.xfail":
            counts["xfailed"] += 1
        elif skipped is not None:
            counts["skipped"] += 1
            skips.append((name, skipped.get("message", "") or (skipped.text or "").strip()))
        else:
            counts["passed"] += 1
    return counts, skips


def main(argv: list[str]) -> int:
    stage = "tests"
    if "--stage" in argv:
        at = argv.index("--stage")
        stage = argv[at + 1]
        del argv[at:at + 2]
    if len(argv) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    report, allow = Path(argv[0]), Path(argv[1])
    if not report.is_file():
        print(f"[{stage}] no test report at {report}: the tests did not run", file=sys.stderr)
        return 1
    patterns = read_allow_list(allow)
    counts, skips = read_report(report)
    unexpected = []
    by_reason: Counter[tuple[str, str]] = Counter()
    for test, reason in skips:
        rule = next((where for pattern, where in patterns if pattern.search(reason)), None)
        if rule is None:
            unexpected.append((test, reason))
        by_reason[(reason, rule or "NOT EXPECTED")] += 1
    print(f"[{stage}] {counts['skipped']} skipped:")
    for (reason, rule), count in sorted(by_reason.items(), key=lambda item: -item[1]):
        print(f"  {count:4d} x {reason}   [{rule}]")
    total = sum(counts.values())
    print(f"[{stage}] {counts['passed']} passed, {counts['failed']} failed, "
          f"{counts['errors']} errors, {counts['skipped']} skipped, {counts['xfailed']} xfailed")
    if total == 0:
        print(f"[{stage}] the report holds no test", file=sys.stderr)
        return 1
    if unexpected:
        print(f"[{stage}] {len(unexpected)} skip(s) not in {allow} (a skip must be expected; "
              "fix the cause or add its reason there, with a comment why):", file=sys.stderr)
        for test, reason in unexpected:
            print(f"  {test}: {reason}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
