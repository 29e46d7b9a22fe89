"""ETH/UCY leave-one-out splits (Social-GAN layout) as :class:`TrajectoryWindows`, cached on disk.

Layout under a data root: ``<dataset>/<split>/*.txt`` with ``frame ped x y`` rows, 10 frames =
0.4 s, e.g. ``eth/train/biwi_hotel_train.txt``. Without a root the repository's shipped ETH split
(``data/eth_ucy/eth.tar.xz``, read in memory, never extracted) is used.
"""
from __future__ import annotations

import hashlib
import logging
import os
import tarfile
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from crowdmpc import paths
from crowdmpc.datasets.windows import WindowSettings, cut_windows, parse_annotations

log = logging.getLogger(__name__)

DATASETS = ("eth", "hotel", "univ", "zara1", "zara2")
SPLITS = ("train", "val", "test")
SHIPPED_DATASETS = ("eth",)
_CACHE_VERSION = "1"


def shipped_archive(dataset: str = "eth") -> Path:
    """The compressed split shipped in the repository."""
    return paths.data_dir() / "eth_ucy" / f"{dataset}.tar.xz"


@dataclass
class TrajectoryWindows:
    """All windows of one split, agents stacked window after window.

    ``obs`` (A, 8, 2) and ``fut`` (A, 12, 2) are absolute positions in metres; window ``s`` holds
    agents ``seq_start_end[s, 0]:seq_start_end[s, 1]``. ``window_source[s]`` indexes ``sources``
    (the file a window came from) and ``window_frame[s]`` is its first frame id.
    """

    obs: np.ndarray
    fut: np.ndarray
    seq_start_end: np.ndarray
    sources: tuple[str, ...] = ()
    window_source: np.ndarray | None = None
    window_frame: np.ndarray | None = None
    ped_id: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.obs.ndim != 3 or self.obs.shape[2] != 2:
            raise ValueError(f"obs must be (A, T_obs, 2), got {self.obs.shape}")
        if self.fut.shape[0] != self.obs.shape[0] or self.fut.ndim != 3 or self.fut.shape[2] != 2:
            raise ValueError(f"fut must be (A, T_pred, 2) with A={self.obs.shape[0]}, got {self.fut.shape}")
        if self.seq_start_end.ndim != 2 or self.seq_start_end.shape[1] != 2:
            raise ValueError(f"seq_start_end must be (S, 2), got {self.seq_start_end.shape}")
        S = len(self.seq_start_end)
        if self.window_source is None:
            self.window_source = np.zeros(S, dtype=np.int64)
        if self.window_frame is None:
            self.window_frame = np.zeros(S, dtype=np.float64)
        if self.ped_id is None:
            self.ped_id = np.arange(self.num_agents, dtype=np.float64)

    @property
    def num_windows(self) -> int:
        return int(len(self.seq_start_end))

    @property
    def num_agents(self) -> int:
        return int(self.obs.shape[0])

    def window(self, s: int) -> tuple[np.ndarray, np.ndarray]:
        """Observed (M, 8, 2) and future (M, 12, 2) positions of window ``s``."""
        if not -self.num_windows <= s < self.num_windows:
            raise IndexError(f"window {s} out of range for {self.num_windows} windows")
        a, b = self.seq_start_end[s]
        return self.obs[a:b], self.fut[a:b]

    def subset(self, windows: np.ndarray | list[int]) -> "TrajectoryWindows":
        """A new set holding only the given windows (in the given order)."""
        idx = np.asarray(windows, dtype=np.int64).reshape(-1)
        spans = [np.arange(*self.seq_start_end[s]) for s in idx]
        agents = np.concatenate(spans) if spans else np.zeros(0, dtype=np.int64)
        n = np.array([len(x) for x in spans], dtype=np.int64)
        ends = np.cumsum(n)
        return TrajectoryWindows(
            obs=self.obs[agents],
            fut=self.fut[agents],
            seq_start_end=np.stack([ends - n, ends], axis=1).reshape(-1, 2),
            sources=self.sources,
            window_source=self.window_source[idx],
            window_frame=self.window_frame[idx],
            ped_id=self.ped_id[agents],
        )


def read_split_files(dataset: str, split: str, data_dir: str | Path | None = None) -> list[tuple[str, bytes]]:
    """(name, bytes) of each annotation file of the split, sorted by name."""
    if data_dir is None:
        if dataset not in SHIPPED_DATASETS:
            raise ValueError(
                f"dataset {dataset!r} is not shipped (only {SHIPPED_DATASETS}); "
                "pass data_dir (--data-dir) pointing at the full ETH/UCY root"
            )
        archive = shipped_archive(dataset)
        if not archive.is_file():
            raise FileNotFoundError(f"shipped split {archive} is missing; pass data_dir (--data-dir)")
        prefix = f"{dataset}/{split}/"
        out = []
        with tarfile.open(archive, "r:xz") as tar:
            for member in tar.getmembers():
                if member.isfile() and member.name.startswith(prefix) and member.name.endswith(".txt"):
                    fh = tar.extractfile(member)
                    assert fh is not None
                    out.append((member.name, fh.read()))
        if not out:
            raise FileNotFoundError(f"{archive} holds no files under {prefix}")
        return sorted(out)
    root = Path(data_dir)
    folder = root / dataset / split
    if not folder.is_dir():
        raise FileNotFoundError(
            f"data_dir {root} has no {dataset}/{split}/ folder (expected the Social-GAN layout)"
        )
    files = sorted(p for p in folder.iterdir() if p.is_file() and p.suffix == ".txt")
    if not files:
        raise FileNotFoundError(f"no .txt annotation files in {folder}")
    return [(f"{dataset}/{split}/{p.name}", p.read_bytes()) for p in files]


def _cache_key(files: list[tuple[str, bytes]], settings: WindowSettings) -> str:
    h = hashlib.sha256()
    h.update(f"v{_CACHE_VERSION};{sorted(asdict(settings).items())}".encode())
    for name, blob in files:
        h.update(name.encode() + b"\0" + hashlib.sha256(blob).digest())
    return h.hexdigest()[:24]


def _build(files: list[tuple[str, bytes]], settings: WindowSettings) -> TrajectoryWindows:
    trajs, sse, src, frames, peds = [], [], [], [], []
    offset = 0
    for i, (name, blob) in enumerate(files):
        data = parse_annotations(blob.decode("utf-8", errors="strict"), name)
        fw = cut_windows(data, settings)
        trajs.append(fw.traj)
        sse.append(fw.seq_start_end + offset)
        offset += len(fw.traj)
        src.append(np.full(len(fw.seq_start_end), i, dtype=np.int64))
        frames.append(fw.start_frame)
        peds.append(fw.ped_id)
    traj = np.concatenate(trajs, axis=0)
    return TrajectoryWindows(
        obs=np.ascontiguousarray(traj[:, : settings.obs_len]),
        fut=np.ascontiguousarray(traj[:, settings.obs_len :]),
        seq_start_end=np.concatenate(sse, axis=0).astype(np.int64).reshape(-1, 2),
        sources=tuple(name for name, _ in files),
        window_source=np.concatenate(src),
        window_frame=np.concatenate(frames).astype(np.float64),
        ped_id=np.concatenate(peds).astype(np.float64),
    )


def load_windows(
    dataset: str,
    split: str,
    data_dir: str | Path | None = None,
    *,
    settings: WindowSettings | None = None,
    use_cache: bool = True,
) -> TrajectoryWindows:
    """Load the windows of ``dataset``/``split``.

    ``data_dir``: a root holding ``eth/``, ``hotel/``, ... (Social-GAN layout); ``None`` uses the
    repository's shipped ETH split. Results are cached under :func:`crowdmpc.paths.cache_dir`,
    keyed by the files' content hashes and the window settings, so edits to the data are seen.
    """
    if dataset not in DATASETS:
        raise ValueError(f"dataset must be one of {DATASETS}, got {dataset!r}")
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    settings = settings or WindowSettings()
    files = read_split_files(dataset, split, data_dir)
    key = _cache_key(files, settings)
    cache_file = paths.cache_dir() / "windows" / f"{dataset}_{split}_{key}.npz"
    if use_cache and cache_file.is_file():
        try:
            with np.load(cache_file, allow_pickle=False) as z:
                return TrajectoryWindows(
                    obs=z["obs"], fut=z["fut"], seq_start_end=z["seq_start_end"],
                    sources=tuple(str(s) for s in z["sources"]), window_source=z["window_source"],
                    window_frame=z["window_frame"], ped_id=z["ped_id"],
                )
        except (OSError, KeyError, ValueError) as exc:  # a torn cache file is rebuilt, not trusted
            log.warning("ignoring unreadable cache %s: %s", cache_file, exc)
    windows = _build(files, settings)
    if use_cache:
        cache_file.parent.mkdir(parents=True, exist_ok=True)
        tmp = cache_file.with_suffix(f".{os.getpid()}.tmp.npz")
        np.savez(
            tmp, obs=windows.obs, fut=windows.fut, seq_start_end=windows.seq_start_end,
            sources=np.array(windows.sources, dtype=str), window_source=windows.window_source,
            window_frame=windows.window_frame, ped_id=windows.ped_id,
        )
        os.replace(tmp, cache_file)
    log.debug("%s/%s: %d windows, %d agents", dataset, split, windows.num_windows, windows.num_agents)
    return windows
