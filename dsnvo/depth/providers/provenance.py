"""Provenance of a provider's network: was it trained on the frames being evaluated?"""

from __future__ import annotations

from pathlib import Path


def trained_overlap(provider, root, seq: str, frames: tuple[int, int] | None = None, seq_dir=None) -> str | None:
    """Warning text when ``provider``'s network was trained on frames of sequence ``seq``.

    The checkpoint's ``meta["trained_on"]`` names the sequence directory
    (resolved) and frame range. Same directory -> "trained on"; same sequence
    name elsewhere -> "possibly the same recording".

    Parameters
    ----------
    provider : DepthProvider
        The provider; adapters (objects with ``.inner``) are unwrapped.
    root : str or Path
        Dataset root of the evaluated sequence.
    seq : str
        Sequence name (``"kitti-depth"``: ``root`` itself).
    frames : (int, int), optional
        Evaluated frame range ``[start, stop)``; default all frames.
    seq_dir : str or Path, optional
        The evaluated sequence's folder where it is not ``root/sequences/seq`` (a KITTI raw drive).

    Returns
    -------
    str or None
        The warning, or None when there is no overlap (or no record).
    """
    inner = provider
    while hasattr(inner, "inner"):
        inner = inner.inner
    meta = getattr(inner, "meta", None)
    if not meta or not meta.get("trained_on"):
        return None
    if seq_dir is not None:
        here = Path(seq_dir).resolve()
    else:
        here = (Path(root) / "sequences" / seq).resolve() if seq != "kitti-depth" else Path(root).resolve()
    for t in meta["trained_on"]:
        a, b = t.get("frames", [0, 0])
        lo, hi = frames if frames else (0, 10**9)
        if max(a, lo) >= min(b, hi):
            continue
        where = Path(t["seq_dir"]) if t.get("seq_dir") else (
            Path(t["root"]) / "sequences" / t["seq"] if t.get("seq") != "kitti-depth" else Path(t["root"]))
        if where.resolve() == here:
            return f"the network was trained on frames {a}-{b - 1} of {here}: these results are not held-out"
        if t.get("seq") == seq:
            return (f"the network was trained on frames {a}-{b - 1} of a sequence named {seq} ({where}): "
                    "if it is the same recording, these results are not held-out")
    return None
