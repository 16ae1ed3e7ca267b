"""The document runner itself (tests/docrun.py): the comparison of an output with a document's text, the
markers, the update mode.  The documents themselves are run by tests/test_docs.py."""

from __future__ import annotations

import re

import pytest

import docrun
from docrun import Context, Options, Output, check_step, compare_output, numbers_agree, parse_document


def _readme_calibrate():
    """The README's first session block and its `eyetohand calibrate table1.csv -o calib.json` step."""
    block = next(b for b in parse_document("README.md") if b.kind == "shell")
    step = next(s for s in block.steps if s.command == "eyetohand calibrate table1.csv -o calib.json")
    return block, step


def _as_printed(step, old: str | None = None, new: str | None = None) -> list[str]:
    """The step's output as the document shows it, with ``old`` replaced by ``new`` on the first line
    that has it."""
    lines = [o.text for o in step.lines()]
    if old is not None:
        k = next(i for i, s in enumerate(lines) if old in s)
        lines[k] = lines[k].replace(old, new, 1)
    return lines


def test_the_readme_table_as_written_passes():
    block, step = _readme_calibrate()
    assert check_step(block, step, _as_printed(step), 0, Context()) == []


def test_a_last_digit_perturbed_passes():
    """The pinhole row's cv se printed 0.03222 on another machine against the README's 0.03223."""
    block, step = _readme_calibrate()
    got = _as_printed(step, "0.03223", "0.03222")
    assert any("0.03222" in s for s in got)
    assert check_step(block, step, got, 0, Context()) == []
    assert check_step(block, step, _as_printed(step, "0.03223", "0.03224"), 0, Context()) == []


def test_a_number_that_moved_fails_naming_document_block_line_and_both_numbers():
    block, step = _readme_calibrate()
    line = next(o.line for o in step.lines() if "0.03223" in o.text)
    problems = check_step(block, step, _as_printed(step, "0.03223", "0.03300"), 0, Context())
    assert len(problems) == 1
    msg = problems[0]
    assert msg.startswith(f"README.md line {line} (block at line {block.line}): "
                          "`eyetohand calibrate table1.csv -o calib.json`: ")
    assert "number 0.03223 in the document, 0.03300 in the output (tolerance 1e-05)" in msg
    # two units off is off
    assert check_step(block, step, _as_printed(step, "0.03223", "0.03225"), 0, Context())


def test_text_differences_fail():
    block, step = _readme_calibrate()
    for old, new in [("chose homography+rbf", "chose lens+rbf"), ("  pinhole", "  pinhole-k1"),
                     ("admitted", "admited"), ("wrote calib.json", "wrote calib.json!")]:
        problems = check_step(block, step, _as_printed(step, old, new), 0, Context())
        assert len(problems) == 1 and "text differs" in problems[0], (old, problems)


def test_missing_extra_lines_and_exit_status_fail():
    block, step = _readme_calibrate()
    got = _as_printed(step)
    short = check_step(block, step, got[:-1], 0, Context())
    assert len(short) == 1 and "the output ends here" in short[0] and "wrote calib.json" in short[0]
    extra = check_step(block, step, got + ["warning: something new"], 0, Context())
    assert len(extra) == 1 and "1 more lines than the document" in extra[0] and "something new" in extra[0]
    status = check_step(block, step, got, 2, Context())
    assert len(status) == 1 and "exit status 2, the document shows no [exit N] (so 0)" in status[0]


@pytest.mark.parametrize("expected, got, ok", [
    ("0.03223", "0.03222", True),
    ("0.0322", "0.0330", False),
    ("0.0545", "0.05451", True),          # %.4g printed one digit more: within the coarser unit
    ("0.05451", "0.0545", True),
    ("5.456e-06", "5.457e-06", True),
    ("5.456e-06", "5.458e-06", False),
    ("16", "17", False),                  # integers (counts, ids) are exact
    ("16", "16", True),
    ("1", "0.9999", True),                # a rounded 1 against a value printed with a fraction
    ("+0.00000", "-0.00000", True),
    ("1e999", "1e999", True),             # overflowing numbers compared as text
    ("683.1510960762324", "683.1510960762325", True),   # neighbouring doubles, shortest repr
])
def test_numbers_agree_within_one_unit_of_the_last_digit(expected, got, ok):
    assert numbers_agree(expected, got)[0] is ok


def test_rtol_and_atol_widen_the_tolerance():
    assert not numbers_agree("0.1058334774", "0.1058334801")[0]
    assert numbers_agree("0.1058334774", "0.1058334801", rtol=1e-6)[0]
    assert not numbers_agree("0.1058334774", "0.1058344774", rtol=1e-6)[0]
    assert not numbers_agree("4.6e-18", "9.2e-18")[0]
    assert numbers_agree("4.6e-18", "9.2e-18", atol=1e-15)[0]
    assert numbers_agree("12", "12", rtol=1e-3)[0] and not numbers_agree("12", "13", rtol=1e-3)[0]


def _out(*lines: str) -> list[Output]:
    return [Output(10 + k, s) for k, s in enumerate(lines)]


def test_runs_of_blanks_match_runs_of_blanks_but_not_none():
    opts, ctx = Options(), Context()
    assert compare_output(_out("  lens   12   0.0545"), [" lens 12      0.05451"], opts, ctx) == []
    assert compare_output(_out("lens 12"), ["lens12"], opts, ctx)
    assert compare_output(_out("lens 12"), ["lens 12   "], opts, ctx) == []      # trailing blanks


def test_elision_matches_any_lines_and_anchors_the_rest():
    opts = Options()
    doc = _out("...", "chose lens: lowest CV rms (0.0566 mm)", "wrote cal.json")
    got = ["table", "of", "models", "chose lens: lowest CV rms (0.05661 mm)", "wrote cal.json"]
    assert compare_output(doc, got, opts, Context()) == []
    assert compare_output(doc, got[3:], opts, Context()) == []                     # zero lines elided
    assert compare_output(doc, got[:-1], opts, Context())                           # the last line moved
    middle = _out("first", "...", "needle 1.5", "...", "last")
    assert compare_output(middle, ["first", "a", "needle 1.5", "b", "c", "last"], opts, Context()) == []
    missing = compare_output(middle, ["first", "a", "b", "last"], opts, Context())
    assert missing and missing[0].line == 12 and "not found" in missing[0].message


def test_vary_matches_its_shape_learns_the_value_and_then_holds_it():
    opts = Options(vary=("2026-12-15T00:46:59+00:00", "3bcef329c4415e55"))
    ctx = Context()
    doc = _out("verification (created 2026-12-15T00:46:59+00:00) on 12 pairs",
               "appended (calibration 3bcef329c4415e55)")
    got = ["verification (created 2027-01-02T10:11:12+00:00) on 12 pairs", "appended (calibration 0123abcd4567ef89)"]
    assert compare_output(doc, got, opts, ctx) == []
    assert ctx.vary == {"2026-12-15T00:46:59+00:00": "2027-01-02T10:11:12+00:00",
                        "3bcef329c4415e55": "0123abcd4567ef89"}
    # learned: a later output must show the same value, and a command gets it
    assert compare_output(_out("created 2026-12-15T00:46:59+00:00"), ["created 2027-01-02T10:11:13+00:00"],
                          opts, ctx)
    assert compare_output(_out("created 2026-12-15T00:46:59+00:00"), ["created 2027-01-02T10:11:12+00:00"],
                          opts, ctx) == []
    assert ctx.to_run("map 3bcef329c4415e55") == "map 0123abcd4567ef89"
    # another shape is a difference; so is one text standing for two values on one line
    assert compare_output(doc[1:], ["appended (calibration 0123abcd4567ef8)"], opts, Context())
    two = compare_output(_out("a 3bcef329c4415e55 b 3bcef329c4415e55"), ["a 0123abcd4567ef89 b 0123abcd4567ef80"],
                         opts, Context())
    assert two and "stands for two values" in two[0].message
    # without the marker, the text is compared as text (its digits as numbers)
    assert compare_output(doc[:1], got[:1], Options(), Context())


def test_markers_parse_and_refuse_what_they_do_not_know():
    text = "\n".join(["# T", "<!-- doc: rtol=1e-3 -->", "", "<!-- doc: vary=\"2026-12-15 00:47:01\" port=8765 -->",
                      "```", "$ echo hi", "hi", "```", "", "```", "$ echo 1", "1", "```", "",
                      "<!-- doc: file=x.py -->", "```python", "print(1)", "```", "", "```python", "import x", "```"])
    blocks = parse_document("t.md", text)
    assert [b.kind for b in blocks] == ["shell", "shell", "file", "skip"]
    assert blocks[0].options.rtol == 1e-3 and blocks[0].options.vary == ("2026-12-15 00:47:01",)
    assert blocks[0].options.ports == (8765,)
    assert blocks[1].options.rtol == 1e-3 and blocks[1].options.vary == ()        # the document's rtol
    assert blocks[2].options.file == "x.py"
    for bad, fragment in [("rtol=x", "not a valid value"), ("rtol=-1", "not a valid value"),
                          ("tol=1", "unknown marker key 'tol'"), ("vary", "is not KEY=VALUE"),
                          ("vary='a", "No closing quotation")]:
        with pytest.raises(docrun.DocError, match=re.escape(fragment)):
            parse_document("t.md", f"<!-- doc: {bad} -->\n```\n$ true\n```\n")
    with pytest.raises(docrun.DocError, match="output before the first"):
        parse_document("t.md", "```\nhi\n$ true\n```\n")


def _doc(tmp_path, text: str):
    path = tmp_path / "doc.md"
    path.write_text(text, encoding="utf-8")
    return path


def test_a_document_runs_in_order_in_one_folder_with_files_exit_status_and_paths(tmp_path):
    path = _doc(tmp_path, """# A document

<!-- doc: file=make.py -->
```python
print("made 3.14159")
open("out.txt", "w").write("x 1\\n")
```

```
$ python make.py
made 3.14160
$ cat out.txt && python -c "print('no'); raise SystemExit(1)"
x 1
no
[exit 1]
$ pwd
$PWD
```
""")
    result = docrun.run_document(path, folder=tmp_path / "run")
    assert result.mismatches == [] and result.ran == 3
    bad = _doc(tmp_path, path.read_text().replace("[exit 1]", "[exit 2]").replace("3.14160", "3.1417"))
    result = docrun.run_document(bad, folder=tmp_path / "run2")
    assert len(result.mismatches) == 2
    assert "doc.md line 11 (block at line 9): `python make.py`: number 3.1417 in the document, 3.14159" in result.mismatches[0]
    assert "exit status 1, the document shows [exit 2]" in result.mismatches[1]


def test_update_rewrites_only_the_outputs_that_differ_keeping_elisions_and_vary_texts(tmp_path):
    text = """# A document

<!-- doc: vary=2026-01-01T00:00:00 -->
```
$ printf 'a 1.0001\\nb 2\\n'
a 1.0002
b 2
$ date -u +%Y-%m-%dT%H:%M:%S && printf 'one\\ntwo\\nthree 3.5\\n'
2026-01-01T00:00:00
...
three 4.5
$ printf 'new line\\n'; exit 3
```
"""
    path = _doc(tmp_path, text)
    result = docrun.run_document(path, update=True, folder=tmp_path / "run")
    assert len(result.mismatches) == 3          # three 4.5; the new line; the exit status
    # "a 1.0002" agrees within one unit and stays; the date stays its vary text; the elision stays
    assert path.read_text() == text.replace("three 4.5", "three 3.5").replace(
        "exit 3\n```", "exit 3\nnew line\n[exit 3]\n```")
    assert docrun.run_document(path, folder=tmp_path / "run2").mismatches == []
