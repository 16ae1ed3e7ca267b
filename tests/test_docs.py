"""The documents' examples, run as written (``tests/docrun.py``): each output compared with the text,
numbers within the tolerance the document states (one unit in the last printed digit by default)."""

from __future__ import annotations

import pytest

import docrun

RUNNABLE = [d for d in docrun.documents() if docrun.commands(d)]


@pytest.mark.docs
@pytest.mark.parametrize("doc", RUNNABLE)
def test_document_runs_as_written(doc, tmp_path):
    missing = docrun.missing_programs(doc)
    if missing:
        pytest.skip(f"{doc} needs {', '.join(missing)}, not installed here")
    result = docrun.run_document(doc, folder=tmp_path / "run")
    assert not result.mismatches, f"{len(result.mismatches)} differences; regenerate with " \
        f"`python -m tests.docrun --update {doc}` and review the diff if the code is right:\n\n" \
        + "\n\n".join(result.mismatches)
    assert result.ran == len(docrun.commands(doc)) + sum(len(b.steps) for b in docrun.parse_document(doc)
                                                         if b.kind == "robot")


def test_the_documents_with_examples_are_the_ones_checked():
    """The documents whose examples are run, and their kinds: a document whose session the runner stops
    recognising (a changed fence, a marker that no longer parses) fails here, not silently."""
    kinds = {d: sorted({b.kind for b in docrun.parse_document(d)} - {"skip"}) for d in docrun.documents()}
    assert {d: k for d, k in kinds.items() if k} == {
        "README.md": ["file", "shell"],
        "docs/detection.md": ["file", "shell"],
        "docs/errors.md": ["shell"],
        "docs/plan-and-export.md": ["file", "shell"],
        "docs/robot-link.md": ["robot", "shell"],
        "docs/service.md": ["shell"],
        "docs/workflow.md": ["file", "shell"],
    }
