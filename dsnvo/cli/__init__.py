"""Command line: argument parsing, adapters and exit codes, nothing else.

* :mod:`dsnvo.cli.parser` - the parser (:func:`build_parser`);
* :mod:`dsnvo.cli.pipeline`, :mod:`dsnvo.cli.depth`, :mod:`dsnvo.cli.tools` - one adapter
  per subcommand: parsed arguments -> one typed library call -> the text to print.

Errors derived from :class:`dsnvo.core.errors.DsnvoError` are caught once, in
:func:`main`, and printed as a single line; the exit code is the error class's
``exit_code`` (see README, "Exit codes").
"""

from __future__ import annotations

import sys

from dsnvo.core.errors import DsnvoError

from .parser import build_parser

__all__ = ["build_parser", "main"]


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``dsnvo`` (console script and ``python -m dsnvo``).

    Parameters
    ----------
    argv : list of str, optional
        Arguments without the program name (default ``sys.argv[1:]``).

    Returns
    -------
    int
        0 on success, 2 without a subcommand, the error's ``exit_code`` for a dsnvo error, 130 on Ctrl-C.
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        print(args.func(args))
        return 0
    except DsnvoError as exc:
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"dsnvo: error: {msg}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("dsnvo: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
