#!/usr/bin/python3
"""Print each failed test's message from the JUnit files of `make test`, last in the log.

CI keeps only the tail of what `make test` prints; without this, a failed rostest shows up there
as a count and nothing more.
"""
import pathlib
import sys
import xml.etree.ElementTree as ElementTree

MAX_LINES = 12


def failures(results: pathlib.Path):
    """(file, test case, message) of every failure or error under `results`."""
    for path in sorted(results.rglob("*.xml")):
        try:
            root = ElementTree.parse(path).getroot()
        except ElementTree.ParseError as error:
            yield path.name, "(unreadable)", str(error)
            continue
        for case in root.iter("testcase"):
            for bad in (*case.findall("failure"), *case.findall("error")):
                text = "\n".join(part for part in (bad.get("message", ""), bad.text or "") if part.strip())
                text = text.replace("<![CDATA[", "").replace("]]>", "")   # rosunit escapes its CDATA
                yield path.name, f"{case.get('classname', '')}.{case.get('name', '')}", text


def main(results: str) -> None:
    for name, case, text in failures(pathlib.Path(results)):
        lines = [line for line in text.strip().splitlines() if line.strip()]
        print(f"FAILED {name} {case}:")
        for line in lines[-MAX_LINES:]:
            print(f"    {line}")


if __name__ == "__main__":
    main(sys.argv[1])
