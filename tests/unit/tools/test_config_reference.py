"""The README's configuration reference is the one generated from the code."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from egm_dmp.tools import config_reference

README = Path(__file__).resolve().parents[3] / "README.md"


def test_readme_reference_is_current() -> None:
    text = README.read_text(encoding="utf-8")
    start = text.index(config_reference.BEGIN) + len(config_reference.BEGIN)
    block = text[start : text.index(config_reference.END)]
    assert block.strip() == config_reference.markdown_reference().strip(), (
        "README config reference is stale: "
        "python -m egm_dmp.tools.config_reference --write README.md"
    )


def test_every_field_is_documented() -> None:
    for name, cls in config_reference.sections():
        docs = config_reference._attribute_docs(cls)
        missing = [f.name for f in dataclasses.fields(cls) if f.init and not docs.get(f.name)]
        assert not missing, f"[{name}] fields without an Attributes: entry: {missing}"
