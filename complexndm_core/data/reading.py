"""Reading a Kaggle-format CSV (``measures_v2.csv``) and checking it: the header before the parse,
then every column's values, so that bad data ends in one :class:`DataError` sentence naming the
cause (a missing column, a non-numeric or missing value, a short line, a file too large).

The columns are ``KAGGLE_COLS`` (the bench writes the same); :mod:`complexndm_core.data.frames`
preprocesses and windows the validated frame.
"""
from __future__ import annotations

import csv
import io
import os
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

from complexndm_core.common.text import one_line
from complexndm_core.data.bench import COLUMNS

KAGGLE_COLS = COLUMNS        # the Kaggle data set's columns, which the simulated bench writes too
MAX_CSV_BYTES = 1 << 30                        # default upload limit of validate_csv_header (1 GiB)
_HEADER_BYTES = 1 << 16                        # the header line must fit in the first 64 KiB
_NAN_TEXT = frozenset({"", "nan", "na", "n/a", "null", "none"})  # text counted as missing, not non-numeric


class DataError(ValueError):
    """Bad input data; the message is one sentence naming the cause."""


class DataWarning(UserWarning):
    """Data that is usable but partly ignored (e.g. a profile shorter than one window)."""


def validate_csv_header(path_or_buffer, max_bytes: int | None = MAX_CSV_BYTES) -> None:
    """Cheaply check a CSV before reading it: it exists, is not empty or larger than ``max_bytes``
    (``None``: no limit), its first line is text, and that line names every column of ``KAGGLE_COLS``.

    Accepts a path or a seekable file-like object (e.g. a Streamlit upload); a buffer's position is
    left where it was. Raises ``DataError``; returns ``None`` when the header is fine.
    """
    name = _describe(path_or_buffer)
    if isinstance(path_or_buffer, (str, os.PathLike)):
        path = Path(path_or_buffer)
        if not path.exists():
            raise DataError(f"File {name} does not exist.")
        if not path.is_file():
            raise DataError(f"{name} is not a regular file.")
        size = path.stat().st_size
        _check_size(size, max_bytes, name)
        try:
            with open(path, "rb") as f:
                head = f.read(_HEADER_BYTES)
        except OSError as exc:
            raise DataError(f"File {name} could not be read ({exc.strerror or exc}).") from exc
    elif hasattr(path_or_buffer, "read") and hasattr(path_or_buffer, "seek"):
        size = _buffer_size(path_or_buffer)
        _check_size(size, max_bytes, name)
        pos = path_or_buffer.tell()
        try:
            head = path_or_buffer.read(_HEADER_BYTES)
        finally:
            path_or_buffer.seek(pos)
    else:
        raise DataError(f"Cannot read CSV data from an object of type {type(path_or_buffer).__name__}.")
    _check_header(head, size, name)


def read_csv(path) -> pd.DataFrame:
    """Read a Kaggle-format CSV (path or seekable buffer) and return ``validate_frame`` of it.

    Extra columns are ignored and column order does not matter. Raises ``DataError`` when the
    file is missing, unreadable, not CSV, lacks a column or holds bad values.
    """
    validate_csv_header(path, max_bytes=None)
    name = _describe(path)
    try:
        # No ``usecols``: with it pandas silently truncates ragged rows instead of reporting them.
        with warnings.catch_warnings():   # mixed types in a column: validate_frame names the bad values
            warnings.simplefilter("ignore", pd.errors.DtypeWarning)
            df = pd.read_csv(path)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError, OSError, ValueError) as exc:
        raise DataError(f"File {name} could not be parsed as CSV ({one_line(exc).rstrip('.')}).") from exc
    _check_short_rows(df, name)
    return validate_frame(df)


def _check_short_rows(df: pd.DataFrame, name: str) -> None:
    """``DataError`` for rows with fewer fields than the header: pandas fills their missing trailing
    fields with NaN, which would otherwise read as missing values in many columns. A row counts as
    short when its NaNs are exactly its last two or more fields."""
    na = df.isna().to_numpy()
    rows = np.flatnonzero(na[:, -1]) if na.size else np.zeros(0, np.int64)
    short = []
    for r in rows:
        n_missing = int(np.argmin(na[r, ::-1])) if not na[r].all() else na.shape[1]
        if n_missing >= 2 and na[r].sum() == n_missing:
            short.append((int(r), na.shape[1] - n_missing))
    if short:
        (r, have), more = short[0], len(short) - 1
        raise DataError(f"File {name}: line {r + 2} has {have} of the header's {na.shape[1]} fields"
                        + (f" ({more} more short line(s))" if more else "") + ".")


def validate_frame(df: pd.DataFrame) -> pd.DataFrame:
    """Check a Kaggle-format frame and return a clean copy.

    The result has exactly ``KAGGLE_COLS`` in that order, float64 measurements, int64
    ``profile_id`` and a fresh ``RangeIndex``; row order (time order within a profile) is kept.
    Column names are stripped of surrounding whitespace; extra columns are dropped. Raises
    ``DataError`` naming the missing columns, or each column with non-numeric, missing (NaN),
    infinite or (for ``profile_id``) non-integer values together with the count of bad rows.
    """
    if not isinstance(df, pd.DataFrame):
        raise DataError(f"Expected a pandas DataFrame, got {type(df).__name__}.")
    df = df.rename(columns=lambda c: str(c).strip())
    missing = [c for c in KAGGLE_COLS if c not in df.columns]
    if missing:
        raise DataError(f"The data lack the required column(s) {_names(missing)}.")
    df = df.loc[:, ~df.columns.duplicated()]
    if len(df) == 0:
        raise DataError("The data have no rows.")
    columns, problems = {}, []
    for col in KAGGLE_COLS:
        values, problem = _numeric_column(df[col], col)
        columns[col] = values
        if problem:
            problems.append(problem)
    if problems:
        raise DataError("Bad values: " + "; ".join(problems) + ".")
    columns["profile_id"] = columns["profile_id"].astype(np.int64)
    return pd.DataFrame(columns, columns=list(KAGGLE_COLS))


def _numeric_column(s: pd.Series, col: str) -> tuple[np.ndarray, str | None]:
    """Coerce a column to float64 numbers; return them with a description of its bad values (or None)."""
    if pd.api.types.is_bool_dtype(s) or not pd.api.types.is_numeric_dtype(s):
        num = pd.to_numeric(s, errors="coerce")
        nan_text = s.astype(str).str.strip().str.lower().isin(_NAN_TEXT)
        text = num.isna() & s.notna() & ~nan_text
    else:
        num, text = s, pd.Series(False, index=s.index)
    values = num.to_numpy(np.float64, na_value=np.nan)
    parts = []
    if text.any():
        parts.append(f"{int(text.sum())} non-numeric value(s) (e.g. {s[text].iloc[0]!r})")
    n_nan = int((num.isna() & ~text).sum())
    if n_nan:
        parts.append(f"{n_nan} missing (NaN) value(s)")
    n_inf = int(np.isinf(values).sum())
    if n_inf:
        parts.append(f"{n_inf} infinite value(s)")
    if col == "profile_id" and not parts:
        n_frac = int((values != np.round(values)).sum())
        if n_frac:
            parts.append(f"{n_frac} non-integer value(s)")
    problem = f"column '{col}' has " + " and ".join(parts) if parts else None
    return values, problem


def _check_header(head, size: int, name: str) -> None:
    if size == 0 or len(head) == 0:
        raise DataError(f"File {name} is empty.")
    if isinstance(head, bytes):
        first, newline, _ = head.partition(b"\n")
        if b"\x00" in head:
            raise DataError(f"File {name} is not a CSV text file (it contains binary data).")
        try:
            line = first.decode("utf-8-sig")
        except UnicodeDecodeError as exc:
            raise DataError(f"File {name} is not a CSV text file (its header is not UTF-8 text).") from exc
    else:
        line, newline, _ = str(head).lstrip("\ufeff").partition("\n")
        first = line
    if not newline and len(first) >= _HEADER_BYTES:
        raise DataError(f"File {name} is not a CSV file (no header line within the first {_HEADER_BYTES} bytes).")
    try:
        columns = {c.strip() for c in next(csv.reader(io.StringIO(line.rstrip("\r"))), [])}
    except csv.Error as exc:
        raise DataError(f"File {name} has an unreadable CSV header ({exc}).") from exc
    missing = [c for c in KAGGLE_COLS if c not in columns]
    if missing:
        raise DataError(f"File {name} lacks the required column(s) {_names(missing)}.")


def _buffer_size(buf) -> int:
    size = getattr(buf, "size", None)                 # Streamlit UploadedFile
    if isinstance(size, int):
        return size
    pos = buf.tell()
    try:
        buf.seek(0, io.SEEK_END)
        return buf.tell()
    finally:
        buf.seek(pos)


def _check_size(size: int, max_bytes: int | None, name: str) -> None:
    if max_bytes is not None and size > max_bytes:
        raise DataError(f"File {name} is {size / 2**20:.1f} MiB, above the limit of {max_bytes / 2**20:.1f} MiB.")


def _describe(path_or_buffer) -> str:
    if isinstance(path_or_buffer, (str, os.PathLike)):
        return f"'{os.fspath(path_or_buffer)}'"
    name = getattr(path_or_buffer, "name", None)
    return f"'{name}'" if isinstance(name, str) else "(uploaded data)"


def _names(cols) -> str:
    return ", ".join(f"'{c}'" for c in cols)
