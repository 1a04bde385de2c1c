"""The README is short, its links resolve, and its example runs as written."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"


def _python_blocks(text: str) -> list[str]:
    return re.findall(r"```python\n(.*?)```", text, flags=re.S)


def test_the_readme_is_short_and_its_links_resolve() -> None:
    text = README.read_text(encoding="utf-8")
    assert len(text.splitlines()) <= 200
    targets = re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", text)
    local = [t for t in targets if not re.match(r"[a-z]+://", t)]
    assert local, "the README links into the docs"
    missing = [t for t in local if not (ROOT / t).exists()]
    assert missing == []


def test_every_docs_page_is_in_the_site_nav() -> None:
    import yaml

    nav = (ROOT / "mkdocs.yml").read_text(encoding="utf-8")
    config = yaml.safe_load(nav)
    listed: set[str] = set()

    def walk(entries: list[object]) -> None:
        for entry in entries:
            for value in entry.values() if isinstance(entry, dict) else [entry]:
                if isinstance(value, list):
                    walk(value)
                else:
                    listed.add(str(value))

    walk(config["nav"])
    pages = {str(p.relative_to(ROOT / "docs")) for p in (ROOT / "docs").rglob("*.md")}
    assert pages - listed == set()
    assert len(listed) >= 8


@pytest.mark.slow
def test_the_readme_example_runs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    (block,) = _python_blocks(README.read_text(encoding="utf-8"))
    monkeypatch.chdir(tmp_path)  # the example saves its model file where it runs
    scope: dict[str, object] = {}
    exec(compile(block, "README.md", "exec"), scope)
    assert (tmp_path / "track.npz").exists()
    info = scope["info"]
    assert isinstance(info, dict) and {"intervened", "solver_status"} <= set(info["safety"])
    assert scope["agent"].num_timesteps == 300  # type: ignore[attr-defined]
