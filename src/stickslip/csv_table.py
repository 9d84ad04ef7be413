"""A CSV table with a header of column names, read as written: a records file's and a
posterior table's. pandas alone renames a repeated name, takes a first column for an index
where rows have one field more than the header, and drops values beyond it."""

from __future__ import annotations

import numpy as np
import pandas as pd

from stickslip.errors import StickslipError


def read_named_table(path, error=StickslipError, row_word: str = "row") -> pd.DataFrame:
    """The table of ``path`` over its header's names (each once, every one named; empty ones
    after the last, trailing commas, dropped), its cells as pandas reads them; an empty field
    after the last column is none, a value there is refused (``error``, naming the
    ``row_word`` counted from 1 after the header). pandas' own errors pass through."""
    header = pd.read_csv(path, skipinitialspace=True, nrows=1, header=None).iloc[0].tolist()
    while header and pd.isna(header[-1]):
        header.pop()
    unnamed = [i for i, c in enumerate(header) if pd.isna(c)]
    if unnamed:
        raise error(f"{path}: header column {unnamed[0] + 1} has no name; name every column")
    names = [str(c).strip() for c in header]
    twice = sorted({c for c in names if names.count(c) > 1})
    if twice:
        raise error(f"{path}: column {twice[0]!r} appears {names.count(twice[0])} times in the "
                    "header; name each column once")
    try:
        frame = pd.read_csv(path, skipinitialspace=True, header=None, skiprows=1)
    except pd.errors.EmptyDataError:  # a header alone
        frame = pd.DataFrame(np.empty((0, len(names))))
    beyond = frame.iloc[:, len(names):].notna().any(axis=1).to_numpy()
    if beyond.any():
        raise error(f"{path}: {row_word} {int(np.argmax(beyond)) + 1} has more values than the "
                    f"header's {len(names)} columns; name every column in the header")
    frame = frame.iloc[:, :len(names)].reindex(columns=range(len(names)))  # short rows: NaN
    frame.columns = names
    return frame
