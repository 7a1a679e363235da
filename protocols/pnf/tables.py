"""Text tables as people export them: read a path, upload or text; sniff the separator and the
decimal mark; tell data rows from headers; hint at what a bad cell should be."""

from __future__ import annotations

import csv
import hashlib
import io
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from .settings import PnfError


def read_source(src: str | Path | bytes) -> tuple[str, str, str]:
    """(text, name, sha256) of a path, bytes or text. A str with a newline or comma is text."""
    if isinstance(src, bytes | bytearray):
        data, name = bytes(src), "<upload>"
    elif isinstance(src, str) and ("\n" in src or "," in src):
        data, name = src.encode("utf-8", errors="surrogatepass"), "<text>"
    elif isinstance(src, str | Path):
        path = Path(src)
        name = str(path)
        try:
            data = path.read_bytes()
        except (OSError, ValueError) as exc:
            raise PnfError(
                f"{name}: cannot read: {getattr(exc, 'strerror', None) or exc}"
            ) from None
    else:
        raise PnfError(f"cannot read wrist positions from a {type(src).__name__}")
    digest = hashlib.sha256(data).hexdigest()
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise PnfError(f"{name}: not a UTF-8 text file") from None
    return text, name, digest


def is_number(cell: str) -> bool:
    try:
        float(cell)
    except ValueError:
        return False
    return True


def axis_of(name: str) -> str | None:
    """'x' for names like x, X, x_m, wrist_x, wrist.x, 'x [mm]'; else None."""
    base = re.sub(r"[\[(].*?[\])]", "", name.lower()).strip()
    tokens = [t for t in re.split(r"[\s_.\-/:]+", base) if t]
    if not tokens:
        return None
    for cand in (tokens[-1], tokens[0]):
        if cand in ("x", "y", "z"):
            return cand
    return None


#: Column separators, strongest first. Where ';' or a tab separates the columns, a ',' can only
#: be a decimal mark (spreadsheets in many locales export '0,12;0,34'), so they win over ','.
#: Hand-written rather than csv.Sniffer or pandas' sep=None: both choose ',' for a header-less
#: '0,12;0,34;1,90' file and neither notices a decimal comma; reading one line at a time also
#: keeps the line numbers that every error message names.
_SEPARATORS = (";", "\t", ",")
_SEPARATOR_NAMES = {";": "';'", "\t": "tabs", ",": "','", None: "spaces"}
_COMMA_NUMBER = re.compile(r"[+-]?(?:\d+,\d*|,\d+)(?:[eE][+-]?\d+)?")
_POINT_NUMBER = re.compile(r"[+-]?(?:\d+\.\d*|\.\d+)(?:[eE][+-]?\d+)?")
#: digits with separators and signs only: a data line, not a header of column names.
_NUMBERISH = re.compile(r"[\s\d.,;:|+\-eE]*\d[\s\d.,;:|+\-eE]*")


@dataclass(frozen=True)
class Table:
    """A delimited text file split into cells: ``rows`` are (1-based line number, cells) of the
    non-blank, non-comment lines; numbers written with a decimal comma are given with a point.
    """

    rows: list[tuple[int, list[str]]]
    separator: str | None  #: ';', tab or ','; None: runs of white space
    decimal_comma: bool  #: the file writes its numbers with ',' as the decimal mark
    first_line: int  #: the line the separator was taken from

    @property
    def layout(self) -> str:
        """How the file was read, for messages: "line 1 separates its columns with ';'"."""
        if self.separator is None and self.rows and len(self.rows[0][1]) == 1:
            return (
                f"line {self.first_line} is one column: no separator (',', ';', tab or space) "
                "was found in it"
            )
        mark = " (numbers with a decimal comma)" if self.decimal_comma else ""
        return (
            f"line {self.first_line} separates its columns with "
            f"{_SEPARATOR_NAMES[self.separator]}{mark}"
        )

    def column_count_hint(self, got: int, want: int, cells: Sequence[str] = ()) -> str:
        """What to say after "line N has `got` values, the header has `want`" (``cells``: the
        line's)."""
        hint = f"; {self.layout}"
        other = next(
            (d for d in _SEPARATORS if d != self.separator and any(d in c for c in cells)), None
        )
        if other is not None and other != ",":
            hint += f", but this line holds {_SEPARATOR_NAMES[other]}: separate every line alike"
        elif self.separator == "," and got > want:
            hint += (
                ": if the numbers use ',' as their decimal mark, separate the columns with ';' "
                "or tabs"
            )
        return hint


def _sniff_separator(first: str) -> str | None:
    sep = next((d for d in _SEPARATORS if d in first), None)
    tokens = first.split()
    if sep == "," and len(tokens) > 1 and all(_COMMA_NUMBER.fullmatch(t) for t in tokens):
        return None  # '0,12 0,34 1,90': spaces separate, ',' is the decimal mark
    return sep


def split_table(text: str, name: str = "<text>") -> Table:
    """Split delimited text (',', ';', tab or white space; '#' comments and blank lines skipped)
    into a :class:`Table`. The separator is the first of ';', tab, ',' found on the first line;
    a number with a decimal comma ('0,5') is read as '0.5' (where ',' separates the columns,
    only a quoted cell can hold one). A file mixing '0.5' and '0,5' is refused
    (:class:`PnfError` naming both lines)."""
    lines = text.splitlines()
    first_no, first = next(
        (
            (i, ln)
            for i, ln in enumerate(lines, 1)
            if ln.strip() and not ln.lstrip().startswith("#")
        ),
        (0, ""),
    )
    delim = _sniff_separator(first.strip())
    rows: list[tuple[int, list[str]]] = []
    comma_at: tuple[int, str] | None = None
    point_at: tuple[int, str] | None = None
    for i, line in enumerate(lines, start=1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        if delim is None:
            cells = s.split()
        else:
            # csv handles quoted cells; one line at a time keeps the line numbers exact.
            try:
                cells = next(csv.reader(io.StringIO(s), delimiter=delim))
            except (csv.Error, StopIteration):
                raise PnfError(f"{name}: line {i}: cannot split into columns") from None
        cells = [c.strip().strip('"').strip("'").strip() for c in cells]
        for j, c in enumerate(cells):
            if _COMMA_NUMBER.fullmatch(c):
                comma_at = comma_at or (i, c)
                cells[j] = c.replace(",", ".")
            elif point_at is None and _POINT_NUMBER.fullmatch(c):
                point_at = (i, c)
        rows.append((i, cells))
    if comma_at and point_at:
        where = (
            f"line {comma_at[0]} has {comma_at[1]!r} and {point_at[1]!r}"
            if comma_at[0] == point_at[0]
            else f"line {comma_at[0]} has {comma_at[1]!r}, line {point_at[0]} has {point_at[1]!r}"
        )
        raise PnfError(
            f"{name}: mixed decimal marks: {where}; write every number with the same decimal mark"
        )
    return Table(
        rows=rows, separator=delim, decimal_comma=comma_at is not None, first_line=first_no
    )


def looks_like_data(cells: Sequence[str]) -> bool:
    """Whether a would-be header row holds only numbers and separators (no column names)."""
    filled = [c for c in cells if c]
    return bool(filled) and all(_NUMBERISH.fullmatch(c) for c in filled)


def number_hint(cell: str) -> str:
    """A hint for a cell that is not a number: a stray separator or thousands separators."""
    for sep in (";", "\t"):
        if sep in cell:
            what = "a tab" if sep == "\t" else f"a {sep!r}"
            return (
                f" (it holds {what}: does this line separate its columns differently from the "
                "first line?)"
            )
    if re.fullmatch(r"[+-]?\d{1,3}(?:[.,]\d{3})+(?:[.,]\d+)?", cell):
        return " (write numbers without thousands separators, e.g. 1234.5)"
    return ""
