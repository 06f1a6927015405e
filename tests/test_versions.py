"""The tested set (constraints.txt): installed as tested, recorded in studies, warned about."""

from __future__ import annotations

import logging

import pytest

from optistate_env import versions
from optistate_env.study.report import versions_doc, versions_section


def test_this_install_is_the_tested_set():
    """CI installs with `-c optistate_env/constraints.txt`: every pinned package is there at
    its pinned version (so the file is what the suite actually ran with)."""
    assert versions.mismatches() == []


def test_constraints_pin_the_required_packages():
    pins = versions.tested_versions()
    for name in ("torch", "torchrl", "tensordict", "gymnasium", "mujoco", "pin", "casadi",
                 "osqp", "numpy", "scipy", "numba"):  # fmt: skip
        assert name in pins, name
    assert pins["torch"] == "2.13.0"  # the CPU build on the machine's disk


def test_a_moved_dependency_is_named():
    tested = {"mujoco": "4.0.1", "numpy": "2.4.6", "pytest": "9.2.0"}
    running = {"mujoco": "4.1.0", "numpy": "2.4.6", "pytest": None}  # pytest: test-only
    bad = versions.mismatches(tested, running)
    assert bad == [("mujoco", "4.0.1", "4.1.0")]
    assert str(bad[0]) == "mujoco 4.1.0 (tested 4.0.1)"
    # a local build label is the same release
    assert versions.mismatches({"torch": "2.13.0"}, {"torch": "2.13.0+cpu"}) == []
    assert versions.mismatches({"osqp": "1.1.3"}, {"osqp": None}) == [("osqp", "1.1.3", None)]


def test_reproduce_warns_on_untested_versions(monkeypatch, caplog):
    monkeypatch.setattr(
        versions, "running_versions", lambda names=None: {**dict.fromkeys(names, "0.0.1")}
    )
    with caplog.at_level(logging.WARNING, logger="optistate_env.versions"):
        bad = versions.warn_if_untested("reproduce profile=tiny")
    assert bad and "mujoco 0.0.1 (tested" in caplog.text
    assert "pip install -c" in caplog.text


def test_report_records_every_version():
    doc = versions_doc()
    assert set(versions.tested_versions()) <= set(doc["running"])
    assert doc["running"]["python"]
    text = "\n".join(versions_section(doc))
    assert "tested versions" in text and "mujoco" in text
    moved = {"running": {"mujoco": "4.0.1"}, "untested": [["mujoco", "4.1.0", "4.0.1"]]}
    assert "differs from the tested set** in mujoco 4.0.1 (tested 4.1.0)" in "\n".join(
        versions_section(moved)
    )


def test_malformed_constraints_are_refused(tmp_path):
    f = tmp_path / "c.txt"
    f.write_text("# comment\nnumpy==2.4.6\nscipy>=1\n")
    with pytest.raises(ValueError, match=r"c.txt:3: expected 'name==version'"):
        versions.tested_versions(f)
    with pytest.raises(ValueError, match="not found"):
        versions.tested_versions(tmp_path / "missing.txt")


def test_a_run_without_the_test_tools_is_not_warned_about():
    """The README's main command installs without the test extra: its absent test tools are no
    mismatch, an absent runtime package is."""
    closure = versions.runtime_closure()
    assert {"mujoco", "torch", "pin", "numpy"} <= closure
    assert not {"pytest", "hypothesis", "ruff", "import-linter"} & closure
    tested = versions.tested_versions()
    running = {n: (None if n not in closure else v) for n, v in tested.items()}
    running["torch"] += "+cpu"
    assert versions.mismatches(tested, running) == []
    running["numba"] = None
    assert versions.mismatches(tested, running) == [("numba", tested["numba"], None)]
