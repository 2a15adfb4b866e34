"""docs/parameters.md is generated from the ParamSpec tables and current (issue 18)."""
from __future__ import annotations

from ffsm_graph import param_docs


def test_parameters_doc_is_current():
    assert param_docs.OUT.read_text() == param_docs.markdown(), 'regenerate: python -m ffsm_graph.param_docs'


def test_every_spec_is_in_the_doc():
    text = param_docs.markdown()
    for _, _, specs in param_docs.NODES:
        for s in specs:
            assert f'| `{s.name}` |' in text
