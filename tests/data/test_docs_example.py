"""The training example in docs/data.md runs as written on a collected dataset."""

from __future__ import annotations

import re
from pathlib import Path

from optistate_env.data.collect import collect

DOC = Path(__file__).parents[2] / "docs" / "data.md"


def test_docs_example_trains_a_tiny_model(tmp_path, capsys):
    out = tmp_path / "d"
    collect({"out": str(out), "terrains": "flat", "seconds": 0.5, "trajectories": 2,
             "workers": 1, "depth": False, "frames_per_batch": 50, "progress": False})  # fmt: skip
    blocks = re.findall(r"```python\n(.*?)```", DOC.read_text(), flags=re.S)
    code = next(b for b in blocks if "window_batches" in b)
    code = code.replace('DATASET = "runs/dataset"', f"DATASET = {str(out)!r}")
    exec(compile(code, str(DOC), "exec"), {})
    printed = capsys.readouterr().out
    first, last = map(float, re.findall(r"first loss ([\d.]+), last ([\d.]+)", printed)[0])
    assert last < first  # it learns something
