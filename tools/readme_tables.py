"""The README's generated tables, from the one place each fact is declared.

- ``noise``: every noise setting, from the noise models' own declarations (:attr:`qnav.noise.Noise.PARTS`
  and :mod:`qnav.noise.device`);
- ``flags``: every ``qnav train`` flag, from :class:`qnav.config.TrainConfig`'s fields (default, accepted
  values, help), as ``qnav train --help`` generates them.

Each table sits in README.md between ``<!-- table:NAME -->`` and ``<!-- /table:NAME -->``.
``python tools/readme_tables.py`` rewrites them; ``--check`` exits 1 if any differs (tests/test_docs.py
runs the check).
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

README = Path(__file__).resolve().parent.parent / "README.md"


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def noise_table() -> str:
    from qnav.noise import Noise
    from qnav.noise import device as device_settings
    from qnav.noise.part import BASES

    rows = [(device_settings.OPTIONS, ("device",), device_settings.SUMMARY)]
    rows += [(part.OPTIONS, part.BASES, part.SUMMARY) for part in Noise.PARTS]
    lines = ["| `make_backend` setting | `qnav train` flag | applies to | meaning |", "|---|---|---|---|"]
    for options, bases, summary in rows:
        settings = ", ".join(f"`{o.name}=`" for o in options)
        flags = ", ".join(f"`{o.flag}`" for o in options if o.cli) or "-"
        where = "every base" if tuple(bases) == BASES else ", ".join(f"`{b}`" for b in bases)
        lines.append(f"| {settings} | {flags} | {where} | {_cell(summary)} |")
    return "\n".join(lines)


def flags_table() -> str:
    import dataclasses

    from qnav.config import TrainConfig

    defaults = TrainConfig()
    lines = ["| flag | default | meaning |", "|---|---|---|"]
    for f in dataclasses.fields(TrainConfig):
        flag = "--" + f.name.replace("_", "-")
        choices = f.metadata.get("choices")
        if choices:
            flag += " {" + ",".join(str(c) for c in choices) + "}"
        default = getattr(defaults, f.name)
        if f.name == "env":
            default, flag = "training env", flag + " KEY=JSON"
        shown = "none" if default is None else default
        lines.append(f"| `{flag}` | {_cell(str(shown))} | {_cell(f.metadata['help'])} |")
    return "\n".join(lines)


TABLES = {"noise": noise_table, "flags": flags_table}


def render(text: str) -> str:
    """``text`` with every generated table replaced by its current content."""
    for name, make in TABLES.items():
        pattern = re.compile(rf"(<!-- table:{name} -->\n).*?(<!-- /table:{name} -->)", re.S)
        if not pattern.search(text):
            raise ValueError(f"README.md has no table {name!r} (<!-- table:{name} --> ... <!-- /table:{name} -->)")
        text = pattern.sub(lambda m, make=make: m.group(1) + make() + "\n" + m.group(2), text)
    return text


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="exit 1 if README.md's tables are out of date")
    parser.add_argument("--readme", type=Path, default=README)
    args = parser.parse_args(argv)
    text = args.readme.read_text()
    new = render(text)
    if args.check:
        if new != text:
            print(
                f"{args.readme}: generated tables are out of date; run python tools/readme_tables.py", file=sys.stderr
            )
            return 1
        return 0
    args.readme.write_text(new)
    return 0


if __name__ == "__main__":
    sys.exit(main())
