"""Results tables like the paper's Table tab:slam: rows sequences, columns methods.

``rows[seq][method]`` is a value (ATE RMSE in metres for the paper's table)
or ``None`` for a failed / missing run, printed as "-". The best value of each
row (``best="min"`` or ``"max"``; ``None`` for no highlighting) is bold:
``**x**`` in Markdown, ``\\textbf{x}`` in LaTeX; CSV carries no formatting.
Ties are all bold. Columns appear in the order methods are first met.
"""

from __future__ import annotations

import csv
import io
import math
import numbers

from dsnvo.core.errors import EvalError

Rows = dict[str, dict[str, "float | None"]]


def _methods(rows: Rows) -> list[str]:
    out: list[str] = []
    for row in rows.values():
        for m in row:
            if m not in out:
                out.append(m)
    return out


def method_label(depth: str, ba: bool) -> str:
    """A table column: ``<depth>`` or ``<depth> + BA``."""
    return f"{depth}{' + BA' if ba else ''}"


def is_number(v) -> bool:
    """A finite real number (not a bool, not None): a cell that can be formatted and ranked."""
    return v is not None and isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(float(v))


def best_methods(row: dict, methods: list[str], best: str | None) -> set[str]:
    """The methods of ``row`` with the lowest (``best = "min"``) or highest (``"max"``) value; none
    for ``best = None``."""
    if best is None:
        return set()
    if best not in ("min", "max"):
        raise EvalError(f"best must be 'min', 'max' or None, got {best!r}")
    vals = {m: float(row[m]) for m in methods if is_number(row.get(m))}
    if not vals:
        return set()
    target = (min if best == "min" else max)(vals.values())
    return {m for m, v in vals.items() if v == target}


def _cells(rows: Rows, best: str | None, fmt: str, bold) -> tuple[list[str], list[list[str]]]:
    methods = _methods(rows)
    body = []
    for seq, row in rows.items():
        winners = best_methods(row, methods, best)
        cells = [str(seq)]
        for m in methods:
            v = row.get(m)
            if not is_number(v):
                cells.append("-")
            else:
                s = fmt.format(float(v))
                cells.append(bold(s) if m in winners else s)
        body.append(cells)
    return methods, body


def to_markdown(rows: Rows, best: str | None = "min", fmt: str = "{:.4f}", corner: str = "Sequence") -> str:
    """GitHub-flavoured Markdown table; best value per row in ``**bold**``, "-" for None."""
    methods, body = _cells(rows, best, fmt, lambda s: f"**{s}**")
    head = [corner, *methods]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] + ["---:"] * len(methods)) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in body]
    return "\n".join(lines) + "\n"


def to_csv(rows: Rows, fmt: str = "{:.4f}", corner: str = "sequence") -> str:
    """CSV text (header ``sequence,<methods...>``); "-" for None, no highlighting."""
    methods, body = _cells(rows, None, fmt, lambda s: s)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow([corner, *methods])
    w.writerows(body)
    return buf.getvalue()


_LATEX_SPECIAL = {"&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_", "{": r"\{", "}": r"\}"}


def _tex(s: str) -> str:
    return "".join(_LATEX_SPECIAL.get(c, c) for c in s)


def to_latex(
    rows: Rows,
    best: str | None = "min",
    fmt: str = "{:.4f}",
    caption: str | None = None,
    label: str | None = None,
    corner: str = "Sequence",
) -> str:
    """LaTeX ``tabular`` in the style of the paper's Table tab:slam (bold header, ``\\textbf`` best, "-" failures).

    Wrapped in a ``table`` environment when ``caption`` or ``label`` is given.
    Sequence and method names are escaped.
    """
    methods, body = _cells(rows, best, fmt, lambda s: f"\\textbf{{{s}}}")
    cols = "c|" * len(methods) + "c"
    out = [f"\\begin{{tabular}}{{{cols}}}", "\\hline"]
    out.append(" & ".join(f"\\textbf{{{_tex(h)}}}" for h in [corner, *methods]) + " \\\\\\hline \\hline")
    for r in body:
        out.append(" & ".join([_tex(r[0]), *r[1:]]) + " \\\\")
    out[-1] += "\\hline"
    out.append("\\end{tabular}")
    if caption or label:
        pre = ["\\begin{table}[]", "\\centering"]
        if caption:
            pre.append(f"\\caption{{{caption}}}")
        if label:
            pre.append(f"\\label{{{label}}}")
        out = pre + out + ["\\end{table}"]
    return "\n".join(out) + "\n"


class ResultsTable:
    """Accumulates ``(sequence, method) -> value`` cells and renders them.

    ``add(seq, method, value)`` with ``value=None`` for a failed run; ``add_result``
    takes a :func:`dsnvo.eval.metrics.evaluate` result (None when failed).
    """

    def __init__(self, best: str | None = "min", fmt: str = "{:.4f}"):
        self.rows: Rows = {}
        self.best = best
        self.fmt = fmt

    def add(self, seq: str, method: str, value: float | None) -> None:
        """Set the cell ``(seq, method)`` to ``value`` (None: a failed run)."""
        self.rows.setdefault(str(seq), {})[str(method)] = None if value is None else float(value)

    def add_result(self, seq: str, method: str, result: dict | None, key: str = "rmse") -> None:
        """Set the cell ``(seq, method)`` from an :func:`dsnvo.eval.metrics.evaluate` result's ``key`` (None when failed)."""
        from .metrics import table_value

        self.add(seq, method, table_value(result, key))

    def markdown(self) -> str:
        """The table as Markdown, the best value per row marked (see :func:`to_markdown`)."""
        return to_markdown(self.rows, self.best, self.fmt)

    def csv(self) -> str:
        """The table as CSV (see :func:`to_csv`)."""
        return to_csv(self.rows, self.fmt)

    def latex(self, **kw) -> str:
        """The table as a LaTeX tabular; keyword arguments go to :func:`to_latex`."""
        return to_latex(self.rows, self.best, self.fmt, **kw)
