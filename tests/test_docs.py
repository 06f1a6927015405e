"""Every example in README.md and docs/*.md runs as written, so the docs cannot drift.

- ```` ```python ```` blocks are compiled, then run in order with one namespace per page (a page
  reads top to bottom), from the repository root, with the replacements of
  :data:`REPLACEMENTS`: the paths a user makes with minutes of compute (a collected dataset, a
  trained GRU, a ViT) point at tiny ones the fixtures make in seconds. A block right after an
  HTML comment ``<!-- no-run: reason -->`` is only compiled; :data:`SKIP` lists the blocks
  skipped here, each with its reason.
- ```` ```bash ```` lines and inline ```optistate ...``` spans: every ``optistate`` command line
  parses: the sub-command exists and its settings resolve (known keys, values of the right type,
  config files readable; :func:`optistate_env.cli.resolve_config`). Placeholders are allowed:
  an ALLCAPS value (``seed=S``) or ``...`` is checked for its key only, ``a|b`` checks each
  alternative, ``[key=value]`` is an optional setting.
"""

from __future__ import annotations

import re
import shlex
from dataclasses import dataclass
from pathlib import Path

import pytest

from optistate_env.cli import COMMANDS, _build_parser, command_settings, resolve_config
from optistate_env.overrides import flat_settings, parse_overrides

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]

# page -> (text in a python block, its replacement with a fixture's path, by fixture name)
REPLACEMENTS: dict[str, list[tuple[str, str]]] = {
    "docs/data.md": [('DATASET = "runs/dataset"', "DATASET = {dataset!r}")],
    "docs/estimators.md": [('DATASET = "runs/dataset"', "DATASET = {dataset!r}")],
    "docs/learning.md": [('"runs/gru_no_vision/last.pt"', "{gru!r}")],
    "docs/perception.md": [('"runs/vit/best.pt"', "{vit!r}"), ('"runs/vit_ds"', "{dataset!r}")],
}
# (page, text in the block) -> why it is not run here. Empty: every block runs.
SKIP: dict[tuple[str, str], str] = {}


@dataclass
class Block:
    page: str  # relative to the repository root
    line: int  # 1-based line of the opening fence
    lang: str
    code: str
    no_run: str | None  # the reason of a <!-- no-run: ... --> marker


def blocks(path: Path) -> list[Block]:
    out, lines = [], path.read_text().splitlines()
    i = 0
    while i < len(lines):
        m = re.match(r"^```(\w+)\s*$", lines[i])
        if not m:
            i += 1
            continue
        start = i
        j = i + 1
        while j < len(lines) and lines[j].strip() != "```":
            j += 1
        prev = next((s for s in reversed(lines[:start]) if s.strip()), "")
        marker = re.match(r"^<!--\s*no-run:\s*(.*?)\s*-->$", prev.strip())
        code = "\n".join(lines[start + 1 : j]) + "\n"
        rel = str(path.relative_to(ROOT))
        out.append(Block(rel, start + 1, m.group(1), code, marker.group(1) if marker else None))
        i = j + 1
    return out


ALL = [b for p in PAGES for b in blocks(p)]
PYTHON_PAGES = sorted({b.page for b in ALL if b.lang == "python"})


def test_the_pages_have_examples_and_the_tables_point_at_them():
    assert len([b for b in ALL if b.lang == "python"]) >= 10
    for page, pairs in REPLACEMENTS.items():
        code = "".join(b.code for b in ALL if b.page == page and b.lang == "python")
        for old, _ in pairs:
            assert old in code, f"{page}: the replaced text {old!r} is gone; update REPLACEMENTS"
    for (page, text), _ in SKIP.items():
        assert any(b.page == page and text in b.code for b in ALL), (page, text)


@pytest.mark.parametrize("block", [b for b in ALL if b.lang == "python"],
                         ids=lambda b: f"{b.page}:{b.line}")  # fmt: skip
def test_every_python_block_compiles(block):
    compile(block.code, f"{block.page}:{block.line}", "exec")


# -- running the python blocks ---------------------------------------------------------------
@pytest.fixture(scope="module")
def fixtures(tmp_path_factory):
    """A collected dataset (2 flat trajectories of 0.5 s with depth), a GRU trained on it for a
    few steps and a small untrained ViT checkpoint: what the pages' paths stand for."""
    import torch

    from optistate_env.data.collect import collect
    from optistate_env.perception.encoder import save_checkpoint
    from optistate_env.perception.vit import ViTAutoencoder, ViTConfig
    from tests.learning.configs import tiny_config
    from trainers.train_gru import train

    root = tmp_path_factory.mktemp("docs")
    dataset = root / "dataset"
    collect({"out": str(dataset), "terrains": "flat", "seconds": 0.5, "trajectories": 2,
             "workers": 1, "depth": True, "baseline": False, "frames_per_batch": 50,
             "progress": False})  # fmt: skip
    gru_over = {"model.hidden": 8, "model.layers": 1, "optim.steps": 4,
                "checkpoint.eval_every": 4}  # fmt: skip
    train(tiny_config(dataset, root / "gru", **gru_over))
    torch.manual_seed(0)
    small = ViTConfig(embed_dim=16, depth=1, num_heads=1, decoder_embed_dim=16,
                      decoder_depth=1, decoder_num_heads=1)  # fmt: skip
    vit = save_checkpoint(root / "vit.pt", ViTAutoencoder(small))
    return {"dataset": str(dataset), "gru": str(root / "gru" / "last.pt"), "vit": str(vit)}


@pytest.mark.parametrize("page", PYTHON_PAGES)
def test_every_python_block_runs(page, fixtures, monkeypatch, capsys):
    monkeypatch.chdir(ROOT)
    namespace: dict = {"__name__": "__docs__"}
    ran = 0
    for b in (b for b in ALL if b.page == page and b.lang == "python"):
        if b.no_run or any(p == page and t in b.code for (p, t) in SKIP):
            continue
        code = b.code
        for old, new in REPLACEMENTS.get(page, []):
            code = code.replace(old, new.format(**fixtures))
        exec(compile(code, f"{page}:{b.line}", "exec"), namespace)
        ran += 1
    assert ran, f"{page}: no block ran"
    for obj in list(namespace.values()):  # environments the examples made
        if hasattr(obj, "close") and type(obj).__module__.split(".")[0] in ("gymnasium", "torchrl"):
            obj.close()


# -- command lines ---------------------------------------------------------------------------
def _command_lines() -> list[tuple[str, int, str]]:
    """(page, line, command line) of every ``optistate ...`` in bash blocks and inline code."""
    found = []
    for path in PAGES:
        rel, text = str(path.relative_to(ROOT)), path.read_text()
        for b in blocks(path):
            if b.lang != "bash":
                continue
            for k, line in enumerate(b.code.replace("\\\n", " ").splitlines()):
                for part in re.split(r"&&|;", line):
                    part = part.split(" #")[0].strip()
                    if re.match(r"^(\w+=\S+\s+)*optistate(\s|$)", part):
                        found.append((rel, b.line + 1 + k, part))
        for m in re.finditer(r"`(optistate(?:\s[^`]*)?)`", text):
            found.append((rel, text[: m.start()].count("\n") + 1, " ".join(m.group(1).split())))
    return found


COMMAND_LINES = _command_lines()


def _known_key(command: str, key: str) -> bool:
    defaults, _, _ = command_settings(command)
    if key in flat_settings(defaults) or key == "config":
        return True
    if command == "train-vit":
        from trainers.train_vit import _dotted

        try:
            return _dotted(key) in flat_settings(defaults)
        except ValueError:
            return False
    return False


def test_the_pages_show_command_lines():
    assert len(COMMAND_LINES) >= 30
    assert {shlex.split(c)[1] for _, _, c in COMMAND_LINES if len(shlex.split(c)) > 1} >= {
        "collect", "train-gru", "train-vit", "encode", "closed-loop", "reproduce", "bench"
    }  # fmt: skip


@pytest.mark.parametrize(("page", "line", "command"), COMMAND_LINES,
                         ids=[f"{p}:{n}" for p, n, _ in COMMAND_LINES])  # fmt: skip
def test_every_command_line_parses(page, line, command, monkeypatch):
    monkeypatch.chdir(ROOT)  # config=configs/... as the pages write it
    words = shlex.split(command)
    words = words[words.index("optistate") + 1 :]
    args = [w for w in words if not (w.startswith("-") or w == "...")]
    if not args or re.fullmatch(r"[A-Z_]+", args[0]):
        return  # `optistate --help`, `optistate COMMAND --help`
    cmd, items = args[0], [w.strip("[]") for w in args[1:]]
    assert cmd in COMMANDS, f"{page}:{line}: no sub-command {cmd!r} ({command})"
    if not any(w in ("-h", "--help") for w in words):
        _build_parser().parse_args([cmd, *items])
    typed, alternatives = [], []
    for item in items:
        key, _, value = item.partition("=")
        assert _known_key(cmd, key), f"{page}:{line}: {cmd} has no setting {key!r} ({command})"
        if value == "..." or re.fullmatch(r"[A-Z_]+", value.split("/")[-1]):
            continue  # a placeholder: the key is enough
        if "|" in value:
            alternatives += [f"{key}={v}" for v in value.split("|")]
        else:
            typed.append(item)
    resolve_config(cmd, parse_overrides(typed))
    for alt in alternatives:
        resolve_config(cmd, parse_overrides([*typed, alt]))
