"""A sweep's results file format: rows as bytes, read back byte by byte.

CSV (`.csv`, a header line) or JSON Lines (`.jsonl`/`.ndjson`), one row per
scenario (`SweepSpec.columns`). `encode_rows` writes complete lines (JSON
rows are strict JSON). `scan_results` reads a file as bytes and cuts it at
its newline bytes, so every offset is exact whatever a line holds; it tells
the rows (the first of each work item), their line numbers, where the good
bytes end and why a last line is not a row, and refuses a file that is not
a results file of the sweep. `check_options` refuses rows of other fixed
options, naming the option. Repeats and cut lines are reported as
`ResultsFileWarning`s naming the file and the line.
"""
from __future__ import annotations

import csv
import io as _io
import json
import math
import os
import warnings
from typing import NamedTuple, NoReturn, Sequence

import numpy as np

from kctss_jax.errors import fail
from kctss_jax.sweep.spec import (IMPLIED_OPTIONS, KEY_COLUMNS, SweepSpec,
                                  WorkItem, text)

# ---------------------------------------------------------------- results file


class ResultsFileWarning(UserWarning):
  """A results file holds repeated rows, or a bad last line to be cut."""


_SEEN: dict = {}   # warnings registry: each distinct warning shown once


def warn(path: str, line: int, message: str) -> None:
  """One warning line, `<path>:<line>: ResultsFileWarning: <message>`."""
  warnings.warn_explicit(message, ResultsFileWarning, filename=path,
                         lineno=line, module=__name__, registry=_SEEN)


def file_format(path: str) -> str:
  ext = os.path.splitext(os.fspath(path))[1].lower()
  if ext == ".csv":
    return "csv"
  if ext in (".jsonl", ".ndjson"):
    return "jsonl"
  fail("out", f"results file must end in .csv or .jsonl, got {path!r}")


def row_key(row: dict) -> tuple[str, ...]:
  """The work item a row belongs to, as text (same for CSV and JSON rows)."""
  return tuple(text(row[c]) for c in KEY_COLUMNS)


def item_key(item: WorkItem) -> tuple[str, ...]:
  s = item.settings
  return tuple(text(v) for v in (s.map, s.agents, s.team, s.competency,
                                  s.failure_rate, item.seed))


def _json_value(value):
  """A JSON-safe cell: non-finite floats become null (strict JSON)."""
  if isinstance(value, (float, np.floating)) and not math.isfinite(value):
    return None
  if isinstance(value, np.generic):
    return value.item()
  return value


def encode_rows(rows: Sequence[dict], columns: Sequence[str], fmt: str) -> bytes:
  """Rows as complete lines of the file format (no CSV header).

  JSON Lines rows are strict JSON: a NaN or infinite metric is written as
  `null` (CSV cells hold `nan` / `inf`).
  """
  buf = _io.StringIO()
  if fmt == "csv":
    writer = csv.writer(buf, lineterminator="\n")
    for row in rows:
      writer.writerow([text(row[c]) for c in columns])
  else:
    for row in rows:
      buf.write(json.dumps({c: _json_value(row[c]) for c in columns},
                           allow_nan=False) + "\n")
  return buf.getvalue().encode("utf-8")


# Every JSON Lines row starts so (`encode_rows`, "map" the first column).
_JSON_ROW_START = b'{"map": '


class _Bad(Exception):
  """A line that is not a row (the reason in the message)."""


def _parse_csv(raw: bytes) -> list[str]:
  try:
    cells = list(csv.reader([raw.decode("utf-8", errors="replace")],
                            strict=True))
  except csv.Error as e:
    raise _Bad(f"not a CSV line: {e}") from None
  if len(cells) != 1:
    raise _Bad("not one CSV line")
  return cells[0]


def _parse_json(raw: bytes) -> dict:
  try:
    row = json.loads(raw.decode("utf-8", errors="replace"))
  except (ValueError, RecursionError) as e:   # JSONDecodeError is a ValueError
    raise _Bad(f"not JSON: {e}") from None
  if not isinstance(row, dict):
    raise _Bad(f"not a JSON object but a {type(row).__name__}")
  return row


class Scan(NamedTuple):
  """What `scan_results` found in a results file."""
  rows: list            # the rows (dicts), the first of each work item
  lines: list           # line number (from 1) of each row in `rows`
  good_bytes: int       # bytes up to the end of the last good line
  cut_line: int         # line number of a bad last line (0: none)
  cut_reason: str       # why that line is not a row ("" if none)
  repeats: int          # rows of a work item seen on an earlier line
  first_repeat: int     # line of the first such row (0: none)
  repeat_of: int        # line of the row it repeats (0: none)
  differing: int        # repeats whose cells differ from the first row


def _foreign(path: str, why: str) -> NoReturn:
  raise ValueError(f"{path}: not a results file of this sweep ({why}); it is "
                   "left as it is: give another file")


def scan_results(path: str, columns: Sequence[str] | None = None) -> Scan:
  """Reads a results file byte by byte; nothing is changed.

  Lines are cut at the newline bytes, so offsets are exact whatever bytes a
  line holds (bytes that are not UTF-8 stay in their row's text as U+FFFD).
  A last line that is not a row -- torn by a kill (no newline) or malformed --
  is reported in `cut_line` and left out of `good_bytes`, provided the file
  is recognisably a results file (a CSV header of these columns, or a JSON
  row before it, or a torn start of one); otherwise the file is refused.

  Args:
    path: a `.csv` or `.jsonl` results file (missing = empty).
    columns: the expected columns; a file with others is refused.

  Returns:
    A `Scan`.

  Raises:
    ValueError: naming the file and the line: a malformed row that is not
      the last line, a header or row with other columns, a file that is not
      a results file, or one that cannot be read.
  """
  path = os.fspath(path)
  fmt = file_format(path)
  if not os.path.exists(path):
    return Scan([], [], 0, 0, "", 0, 0, 0, 0)
  try:
    with open(path, "rb") as f:
      data = f.read()
  except OSError as e:
    raise ValueError(f"{path}: cannot read the results file ({e.strerror})") from None
  pieces = data.split(b"\n")
  complete, tail = pieces[:-1], pieces[-1]
  expect = None if columns is None else list(columns)
  header = expect if fmt == "jsonl" else None
  rows, lines, first_line = [], [], {}
  repeats = first_repeat = repeat_of = differing = 0
  offset, cut_line, cut_reason = 0, 0, ""
  for n, raw in enumerate(complete, 1):
    last = n == len(complete) and not tail
    if fmt == "csv" and header is None:         # line 1: the header
      try:
        cells = _parse_csv(raw)
      except _Bad as e:
        _foreign(path, f"line 1 is not a CSV header: {e}")
      if expect is not None and cells != expect:
        _foreign(path, f"line 1: columns {cells[:20]} are not this sweep's "
                 f"{expect}")
      if "map" not in cells or not set(KEY_COLUMNS) <= set(cells):
        _foreign(path, f"line 1: columns {cells[:20]} lack the key columns "
                 f"{list(KEY_COLUMNS)}")
      header = cells
      offset += len(raw) + 1
      continue
    try:
      if fmt == "csv":
        cells = _parse_csv(raw)
        if len(cells) != len(header):
          raise _Bad(f"{len(cells)} fields, the header has {len(header)}")
        row = dict(zip(header, cells))
      else:
        row = _parse_json(raw)
        if expect is not None and list(row) != expect:
          if not rows and not last:
            _foreign(path, f"line {n}: keys {list(row)[:20]} are not this "
                     f"sweep's {expect}")
          if set(KEY_COLUMNS) <= set(row):
            raise ValueError(f"{path}: line {n}: keys {list(row)} are not "
                             f"this sweep's {expect}; use another file")
          raise _Bad(f"keys {list(row)[:20]} are not this sweep's")
        if not set(KEY_COLUMNS) <= set(row):
          raise _Bad(f"the key columns {list(KEY_COLUMNS)} are missing")
    except _Bad as e:
      if not last:
        raise ValueError(f"{path}: line {n}: malformed row ({e}); fix or "
                         "remove that line") from None
      ours = header is not None if fmt == "csv" else bool(rows)
      if not ours:
        _foreign(path, f"line {n}: {e}")
      cut_line, cut_reason = n, str(e)
      break
    key = row_key(row)
    if key in first_line:
      repeats += 1
      j = first_line[key]
      if not first_repeat:
        first_repeat, repeat_of = n, lines[j]
      if row != rows[j]:
        differing += 1
    else:
      first_line[key] = len(rows)
      rows.append(row)
      lines.append(n)
    offset += len(raw) + 1
  if tail and not cut_line:                     # torn: no newline at the end
    if fmt == "csv" and header is None:
      want = (b"map," if expect is None else
              encode_rows([dict(zip(expect, expect))], expect, "csv")[:-1])
      torn = (want.startswith(tail) if expect is not None
              else tail[:4] == want[:len(tail[:4])])
      if not torn:
        _foreign(path, "line 1 is not (the start of) a header of these columns")
    elif fmt == "jsonl" and not rows:
      k = min(len(tail), len(_JSON_ROW_START))
      if tail[:k] != _JSON_ROW_START[:k]:
        _foreign(path, "line 1 is not a row")
    cut_line, cut_reason = len(complete) + 1, "no newline: a write cut short"
  return Scan(rows, lines, offset, cut_line, cut_reason, repeats,
              first_repeat, repeat_of, differing)


def report_repeats(path: str, scan: Scan) -> None:
  if scan.repeats:
    differ = (f"; {scan.differing} of them differ from it" if scan.differing
              else "")
    warn(path, scan.first_repeat,
          f"{scan.repeats} row(s) repeat the work item of an earlier row "
          f"(first at line {scan.first_repeat}, of line {scan.repeat_of})"
          f"{differ}; each work item is counted once, from its first row")


def read_results(path: str, columns: Sequence[str] | None = None):
  """Reads a results file, without its torn or bad last line.

  Rows that repeat an earlier row's work item are counted once (the first)
  and reported in one `ResultsFileWarning` naming how many and the first
  line.

  Args:
    path: a `.csv` or `.jsonl` results file (missing = empty).
    columns: the expected columns; a file with others raises ValueError.

  Returns:
    (rows, good_bytes): the complete rows (dicts; CSV values as text), one
    per work item, and the byte length of the file up to the end of the
    last good line.

  Raises:
    ValueError: see `scan_results`.
  """
  scan = scan_results(path, columns)
  report_repeats(os.fspath(path), scan)
  return scan.rows, scan.good_bytes


def _options_of(options: str) -> dict[str, str]:
  out = {}
  for part in str(options).split(";"):
    name, _, value = part.partition("=")
    out[name] = value
  return out


def _option_value(options: dict[str, str], name: str) -> str:
  """An option's value for people; a part left out at its implied value
  (`IMPLIED_OPTIONS`, e.g. routing=paper) names that value."""
  if name in options:
    return options[name]
  if name in IMPLIED_OPTIONS:
    return f"{IMPLIED_OPTIONS[name]} (no `{name}=` part)"
  return "(unset)"


def options_difference(theirs, ours: str) -> str:
  """The options that differ, as `name: <theirs> in the file, <ours> here`."""
  a, b = _options_of(text(theirs)), _options_of(ours)
  diffs = [f"{name}: {_option_value(a, name)} in the file, "
           f"{_option_value(b, name)} in this sweep"
           for name in list(b) + [n for n in a if n not in b]
           if a.get(name) != b.get(name)]
  return "; ".join(diffs) or f"{theirs!r} against {ours!r}"


def check_options(path: str, scan: Scan, spec: SweepSpec) -> None:
  """Refuses rows made with other fixed options (naming the option)."""
  options = spec.options()
  for row, n in zip(scan.rows, scan.lines):
    if text(row["options"]) != options or text(row["mode"]) != spec.mode:
      fail(path, f"line {n} was made with other options "
           f"({options_difference(row['options'], options)}); use another "
           "file or the same options")
