"""``docs/config-reference.md`` is what ``python -m tools.config_reference`` prints from the loader's models."""

from __future__ import annotations

from tools.config_reference import DOC, listed_docs, render


def test_the_reference_in_docs_is_up_to_date() -> None:
    assert DOC.read_text(encoding="utf-8") == render(), (
        "docs/config-reference.md is stale: run `python -m tools.config_reference --write`"
    )


def test_every_section_and_free_form_mapping_is_listed_with_its_defaults() -> None:
    text = render()
    rows = {line.split("|")[1].strip(): line for line in text.splitlines() if line.startswith("| `")}
    # a plain key, with its bounds and default, and its docstring
    assert "| number (> 0) | 80.0 | Every configured rigid body" in rows["`realtime.preflight.min_mocap_rate_hz`"]
    # a key of a free-form mapping, from the settings dataclass it becomes
    assert "| integer | 15 |" in rows["`controller.mpc.horizon`"]
    # a nested settings dataclass: its parent's default instance gives the values
    assert "| number | 2.0 |" in rows["`controller.uav.altitude.lam_ps`"]
    assert "| number | 10.0 |" in rows["`controller.uav.attitude.lam_ps`"]
    assert "| string or null | `formation.leader` |" in rows["`ftcc.supervisor.leader`"]  # set by the loader
    assert "**required**" in rows["`duration_s`"]
    for section in ("`vehicles[] (kind: uav)`", "`vehicles[] (kind: ugv)`", "`trajectory.path (type: circle)`"):
        assert f"## {section}" in text


def test_keys_described_in_a_class_docstring() -> None:
    doc = """Settings.

    ``a``: the first; ``b``, ``c``: two at once
    (continued);

    - ``d`` (with a note): an item
      on two lines
    - ``e``: another

    :param f: a Sphinx field
        continued.
    """
    found = listed_docs(doc)
    assert found["a"] == "the first"
    assert found["b"] == found["c"] == "two at once\n(continued)"
    assert " ".join(found["d"].split()) == "an item on two lines"
    assert found["e"] == "another"
    assert " ".join(found["f"].split()) == "a Sphinx field continued."
