"""``python -m data_prep COMMAND ...``: dispatch to the subcommand modules ``data_prep/cmd_<name>.py``.

Each module exposes ``add_arguments(parser)`` and ``run(args) -> int`` (the exit code) and a docstring whose
first line is the command's help. New ``cmd_*.py`` files are picked up automatically.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import pkgutil
import sys

import data_prep
from gcrafter.cli.checks import check_number, check_output_dir, check_output_file, report


def discover() -> dict[str, object]:
    """``{command name: module}`` for every ``data_prep/cmd_<name>.py``, sorted by name."""
    commands = {}
    for info in sorted(pkgutil.iter_modules(data_prep.__path__), key=lambda i: i.name):
        if info.name.startswith("cmd_") and not info.ispkg:
            commands[info.name[4:]] = f"data_prep.{info.name}"
    return commands


def build_parser(commands: dict[str, str], selected: str | None) -> argparse.ArgumentParser:
    """The top-level parser; only the selected command's module is imported (others may need extras)."""
    parser = argparse.ArgumentParser(prog="python -m data_prep", description=__doc__.splitlines()[0])
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, modname in commands.items():
        if name == selected:
            module = importlib.import_module(modname)
            doc = (module.__doc__ or name).strip().splitlines()[0]
            p = sub.add_parser(name, help=doc, description=(module.__doc__ or doc).strip(),
                               formatter_class=argparse.RawDescriptionHelpFormatter)
            module.add_arguments(p)
            p.set_defaults(_run=module.run)
        else:
            sub.add_parser(name, help=f"(see python -m data_prep {name} --help)", add_help=False)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    commands = discover()
    selected = next((a for a in argv if not a.startswith("-")), None)
    if selected is not None and selected not in commands:
        print(f"python -m data_prep: unknown command {selected!r}; expected one of: {' '.join(commands)}",
              file=sys.stderr)
        return 2
    parser = build_parser(commands, selected)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(levelname)s %(name)s: %(message)s")
    if getattr(args, "_run", None) is None:
        parser.print_help()
        return 2
    try:
        check_common_arguments(args)
    except ValueError as e:
        return report(f"python -m data_prep {args.command}", e)
    return int(args._run(args) or 0)


# Flags shared by several commands and not checked by the commands themselves: name -> smallest value.
_AT_LEAST = {"chunk_size": 1, "samples": 1, "limit_clips": 1}


def check_common_arguments(args: argparse.Namespace) -> None:
    """Before a command starts: ``--out`` (a folder) and ``--sheet`` (a file) can be written, counts are in
    range, ``--device`` is a torch device."""
    if getattr(args, "out", None) is not None:
        check_output_dir(args.out)
    if getattr(args, "sheet", None) is not None:
        check_output_file(args.sheet, "--sheet")
    for name, lo in _AT_LEAST.items():
        check_number("--" + name.replace("_", "-"), getattr(args, name, None), minimum=lo, integer=True)
    if getattr(args, "device", None) is not None:
        import torch

        try:
            torch.device(args.device)
        except (RuntimeError, ValueError):
            raise ValueError(f"--device {args.device!r}: not a torch device (cpu, cuda, cuda:1)") from None


if __name__ == "__main__":
    sys.exit(main())
