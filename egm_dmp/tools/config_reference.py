"""The configuration reference of the README, generated from the dataclasses.

Every TOML field, its default and its description come from the section
dataclasses themselves (their ``Attributes:`` docstrings), so the README
cannot drift from the code: ``tests/test_config_reference.py`` compares the
README's block with :func:`markdown_reference`, and

    python -m egm_dmp.tools.config_reference --write README.md

rewrites the block between the ``config-reference`` markers.
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import re
from pathlib import Path
from typing import Any

__all__ = ["BEGIN", "END", "markdown_reference", "sections", "update_readme"]

BEGIN = "<!-- config-reference:start -->"
END = "<!-- config-reference:end -->"


def sections() -> list[tuple[str, type[Any]]]:
    """The TOML sections in file order, with the dataclass each maps onto."""
    from egm_dmp import config
    from egm_dmp.dmp.coupling import CouplingGains
    from egm_dmp.robot.ik import IkConfig
    from egm_dmp.robot.wrench import NetFtConfig, WrenchConfig, WrenchSensorConfig

    return [
        ("daemon", config.DaemonConfig),
        ("realtime", config.RealtimeConfig),
        ("coupling", CouplingGains),
        ("ik", IkConfig),
        ("wrench", WrenchConfig),
        ("wrench.sensor", WrenchSensorConfig),
        ("wrench.netft", NetFtConfig),
        ("limits", config.LimitsConfig),
        ("recording", config.RecordingConfig),
        ("live", config.LiveConfig),
        ("ros", config.RosConfig),
        ("control", config.ControlConfig),
        ("rws", config.RwsConfig),
        ("arms.right / arms.left", config.ArmChannelConfig),
    ]


def _attribute_docs(cls: type[Any]) -> dict[str, str]:
    """Parse the Google-style ``Attributes:`` block of a class docstring."""
    doc = inspect.getdoc(cls) or ""
    _, _, block = doc.partition("Attributes:")
    docs: dict[str, str] = {}
    current = ""
    for line in block.splitlines():
        if line and not line.startswith(" "):
            break  # the next docstring section
        match = re.match(r"^    (\w+)(?: \([^)]*\))?: (.*)$", line)
        if match:
            current = match.group(1)
            docs[current] = match.group(2).strip()
        elif current and line.strip():
            docs[current] += " " + line.strip()
    return docs


def _is_table(field: dataclasses.Field[Any]) -> bool:
    """True for a field that is a nested TOML table (a dataclass, e.g. ``wrench.sensor``)."""
    factory = field.default_factory
    return factory is not dataclasses.MISSING and dataclasses.is_dataclass(factory)


def _default(field: dataclasses.Field[Any]) -> str:
    if field.default is not dataclasses.MISSING:
        value = field.default
    elif field.default_factory is not dataclasses.MISSING:
        value = field.default_factory()
    else:
        return "(required)"
    if isinstance(value, str):
        return f'`"{value}"`'
    if isinstance(value, bool):
        return f"`{str(value).lower()}`"
    if isinstance(value, tuple):
        return "`[" + ", ".join(_scalar(v) for v in value) + "]`"
    return f"`{_scalar(value)}`"


def _scalar(value: Any) -> str:
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def markdown_reference() -> str:
    """Markdown tables of every configuration field: name, default, meaning."""
    out: list[str] = []
    for name, cls in sections():
        docs = _attribute_docs(cls)
        out.append(f"**[{name}]**\n")
        out.append("| key | default | meaning |")
        out.append("|---|---|---|")
        for field in dataclasses.fields(cls):
            if not field.init or _is_table(field):
                continue  # a nested table has its own block, listed in sections()
            text = docs.get(field.name, "").replace("|", "\\|")
            out.append(f"| `{field.name}` | {_default(field)} | {text} |")
        out.append("")
    return "\n".join(out).rstrip() + "\n"


def update_readme(path: Path) -> bool:
    """Rewrite the reference block of ``path``; returns True if it changed."""
    text = path.read_text(encoding="utf-8")
    start, end = text.index(BEGIN) + len(BEGIN), text.index(END)
    new = text[:start] + "\n" + markdown_reference() + text[end:]
    if new == text:
        return False
    path.write_text(new, encoding="utf-8")
    return True


def main() -> None:
    """Print the reference, or rewrite it in a README with ``--write``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--write", type=Path, help="README to update in place")
    args = parser.parse_args()
    if args.write is None:
        print(markdown_reference(), end="")
    else:
        print("updated" if update_readme(args.write) else "unchanged")


if __name__ == "__main__":
    main()
