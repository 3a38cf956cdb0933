"""test/print_failures.py: the failed tests' messages reach the tail of `make test`."""
import importlib.util
import pathlib

import pytest

SPEC = importlib.util.spec_from_file_location("print_failures", pathlib.Path(__file__).with_name("print_failures.py"))
print_failures = importlib.util.module_from_spec(SPEC)
SPEC.loader.exec_module(print_failures)

# What rosunit 1.15 writes for a failed rostest (rosunit.junitxml.TestFailure.xml_element).
ROSUNIT_FAILURE = """<?xml version="1.0" encoding="utf-8"?>
<testsuite errors="0" failures="1" name="unittest.suite.TestSuite" tests="2" time="64.1">
<testcase classname="__main__.BlurredPhaseTest" name="test_ok" time="1.0" />
<testcase classname="__main__.BlurredPhaseTest" name="test_refine" time="64.1">
<failure type="AssertionError">&lt;![CDATA[
Traceback (most recent call last):
  File "check_blurred_phase.py", line 64, in test_refine
AssertionError: 3 not less than or equal to 2.0 : only 1 of the 4 blurred voxels were cleared
]]&gt;</failure></testcase></testsuite>"""

PYTEST_ERROR = """<?xml version="1.0" encoding="utf-8"?><testsuites><testsuite name="pytest" errors="1">
<testcase classname="test.test_x" name="test_y"><error message="failed on setup">fixture 'z' not found</error>
</testcase></testsuite></testsuites>"""


def test_prints_each_failure_with_its_message_and_nothing_for_passes(tmp_path: pathlib.Path, capsys):
    (tmp_path / "pkg").mkdir()
    (tmp_path / "pkg" / "rosunit-blurred_phase.xml").write_text(ROSUNIT_FAILURE)
    (tmp_path / "pkg" / "pytest-unit.xml").write_text(PYTEST_ERROR)
    print_failures.main(str(tmp_path))
    out = capsys.readouterr().out.splitlines()
    assert out[0] == "FAILED pytest-unit.xml test.test_x.test_y:"
    assert out[1:3] == ["    failed on setup", "    fixture 'z' not found"]
    assert out[3] == "FAILED rosunit-blurred_phase.xml __main__.BlurredPhaseTest.test_refine:"
    assert out[-1] == ("    AssertionError: 3 not less than or equal to 2.0 : "
                       "only 1 of the 4 blurred voxels were cleared")
    assert not any("CDATA" in line or "test_ok" in line for line in out)


@pytest.mark.parametrize("text, printed", [("", []), ("<testsuite", ["FAILED broken.xml (unreadable):"])])
def test_an_unreadable_file_is_named_not_fatal(tmp_path: pathlib.Path, capsys, text, printed):
    (tmp_path / "broken.xml").write_text(text or "<testsuite/>")
    print_failures.main(str(tmp_path))
    assert capsys.readouterr().out.splitlines()[:1] == printed
