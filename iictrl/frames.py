"""pandas views of iictrl's tables (optional extra ``iictrl[frames]``).

iictrl returns plain Python objects (lists of dicts, dicts of metrics, an
SQLite store) so that nothing needs pandas; :func:`to_dataframe` turns any
of them into a `pandas.DataFrame`, with nested dicts flattened into
dotted columns (``metrics.V_err_max_last``, ``draw.CL_alpha``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    import pandas

__all__ = ["to_dataframe"]


def _pandas():
    try:
        import pandas
    except ImportError:
        raise ImportError("to_dataframe needs pandas: pip install "
                          "'iictrl[frames]' (or pandas)") from None
    return pandas


def to_dataframe(obj: Any) -> pandas.DataFrame:
    """A `pandas.DataFrame` of a table of iictrl's.

    Parameters
    ----------
    obj : BatchResult, CampaignStore, list of dict, or dict
        A :class:`~iictrl.backends.compiled.BatchResult` of
        :func:`iictrl.simulate_batch`, in long form: one row per case,
        sample and signal, columns ``case``, ``status`` (the case's),
        ``time`` [s], ``kind`` ('output', 'state' or 'input'),
        ``signal`` and ``value`` (the signal's unit; NaN after a case
        failed). A campaign store (one row per case: ``case``,
        ``status``, ``reason``, ``elapsed`` [s], ``draw.<coefficient>``
        [-], ``metrics.<name>``), rows such as
        :func:`iictrl.margins_table` returns (one row per dict), or a
        comparison of :mod:`iictrl.studies.compare` (a dict with
        ``laws``: one row per law, indexed by its name).

    Returns
    -------
    pandas.DataFrame

    Raises
    ------
    ImportError
        Without pandas.
    TypeError
        For any other object.
    """
    pd = _pandas()
    from .backends.compiled import BatchResult
    if isinstance(obj, BatchResult):
        return _batch_frame(pd, obj)
    if callable(getattr(obj, "rows", None)):          # a CampaignStore
        return pd.json_normalize(obj.rows())
    if isinstance(obj, dict) and isinstance(obj.get("laws"), dict):
        laws = obj["laws"]
        frame = pd.json_normalize(
            [{k: v for k, v in m.items() if not _is_series(v)}
             for m in laws.values()])
        frame.index = pd.Index(list(laws), name="law")
        return frame
    if isinstance(obj, list) and all(isinstance(r, dict) for r in obj):
        return pd.json_normalize(obj)
    raise TypeError(f"to_dataframe takes a BatchResult, a CampaignStore, a "
                    f"list of dicts or a comparison dict with 'laws', got "
                    f"{type(obj).__name__}")


def _batch_frame(pd, batch):
    """The long form of a BatchResult (see :func:`to_dataframe`)."""
    d = batch.to_dict()
    T = np.asarray(d["time"], float)
    N, nt = len(d["status"]), len(T)
    parts = []
    for kind, key in (("output", "outputs"), ("state", "states"),
                      ("input", "inputs")):
        sigs = d[key]
        if not sigs:
            continue
        names = list(sigs)
        vals = np.stack([np.asarray(sigs[n], float) for n in names],
                        axis=1)                      # (N, S, nt)
        S = len(names)
        parts.append(pd.DataFrame({
            "case": np.repeat(np.arange(N), S * nt),
            "status": np.repeat(np.asarray(d["status"], object), S * nt),
            "time": np.tile(T, N * S),
            "kind": kind,
            "signal": np.tile(np.repeat(np.asarray(names, object), nt), N),
            "value": vals.reshape(-1)}))
    return pd.concat(parts, ignore_index=True)


def _is_series(value):
    """Time series (arrays, or dicts of them) stay out of a summary
    table."""
    if isinstance(value, dict):
        return any(_is_series(v) for v in value.values())
    return isinstance(value, (list, tuple, np.ndarray)) and np.size(value) > 1
