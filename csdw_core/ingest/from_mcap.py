"""MCAP recordings -> one LeRobot v3 dataset (``csdw ingest mcap``)."""

from __future__ import annotations

import glob
import time
from collections.abc import Iterable
from pathlib import Path

from csdw_core.constants import ACTION, OBS_ENV_STATE, OBS_STATE
from csdw_core.errors import IngestError
from csdw_core.ingest import errors as E
from csdw_core.ingest.align import AlignedEpisode, build_episodes
from csdw_core.ingest.errors import McapIngestError
from csdw_core.ingest.mcap_source import iter_frame_images, read_recording
from csdw_core.ingest.report import ActivityTally, EpisodeEntry, IngestReport, SourceFile
from csdw_core.ingest.staging import ingest_output
from csdw_core.ingest.topic_map import TopicMap, load_topic_map
from csdw_core.ingest.writer import DatasetSink, episode_features, iter_frames
from csdw_core.progress import progress_bar

DEFAULT_TASK = "teleoperated demonstration"


def resolve_inputs(inputs: Iterable[str | Path]) -> list[Path]:
    """Files, directories (their ``*.mcap``) and globs -> unique MCAP paths, in the order given.

    A directory's files and a glob's matches come sorted by name; a file named
    twice keeps its first place. So the dataset's episode order is the order of
    the inputs (the simulator's seed order), never an accident of directory names.

    Raises:
        IngestError: an input matches nothing, or nothing is left.
    """
    out: list[Path] = []
    for item in inputs:
        p = Path(item)
        if p.is_dir():
            found = sorted(p.glob("*.mcap"))
        elif p.is_file():
            found = [p]
        elif glob.has_magic(str(item)):
            found = sorted(Path(g) for g in glob.glob(str(item)) if Path(g).is_file())
        else:
            found = []
        if not found:
            raise McapIngestError(
                f"input {item} matches no MCAP file", kind=E.NO_INPUT, file=str(item)
            )
        out.extend(found)
    unique = list(dict.fromkeys(f.resolve() for f in out))
    if not unique:
        raise McapIngestError("no input files given", kind=E.NO_INPUT)
    return unique


def _seed_of(metadata: dict[str, dict[str, str]]) -> int | None:
    """The demonstration seed of the log's ``episode`` metadata record, if it is a valid one."""
    raw = metadata.get("episode", {}).get("seed")
    try:
        seed = int(raw) if raw is not None else None
    except ValueError:
        return None
    return seed if seed is not None and 0 <= seed < 2**63 else None


def _task_of(metadata: dict[str, dict[str, str]], task: str | None) -> str:
    if task:
        return task
    ep = metadata.get("episode", {})
    return ep.get("task_text") or ep.get("task") or DEFAULT_TASK


def _features(ep: AlignedEpisode, rec_images: dict, topic_map: TopicMap, use_videos: bool):
    extras = {
        n: (topic_map.extras[n].dtype, int(v.shape[1]), ep.extra_names.get(n))
        for n, v in ep.extras.items()
    }
    return episode_features(
        ep.action_names,
        ep.state_names,
        ep.env_names,
        extras,
        {cam: im.shape for cam, im in rec_images.items()},
        use_videos=use_videos,
    )


def _rejected(src: str, exc: IngestError, segment: int = 0) -> EpisodeEntry:
    return EpisodeEntry(
        source=src,
        segment=segment,
        status="rejected",
        kind=getattr(exc, "kind", None),
        reason=str(exc),
        topic=exc.field,
        time_s=getattr(exc, "time_s", None),
    )


def _pair_by_name(action_names: list[str], state_names: list[str]):
    """The command/state pairing by identical names, or None when the names differ."""
    from csdw_core.channels import pair_channels
    from csdw_core.errors import ChannelMapError

    try:
        return pair_channels(action_names, state_names)
    except ChannelMapError:
        return None


def ingest_mcap(
    inputs: Iterable[str | Path],
    topic_map: TopicMap | str | Path,
    out: str | Path,
    fps: int,
    task: str | None = None,
    skip_bad: bool = False,
    overwrite: bool = False,
    progress: bool = True,
    use_videos: bool = False,
) -> IngestReport:
    """Ingest MCAP recordings into one LeRobot v3 dataset at ``out``.

    One file is one episode unless the map's ``split`` cuts it. Without
    ``skip_bad`` the first bad file raises and nothing is written; with it, bad
    files (or segments) are listed as rejected in the report and the rest is
    written. The dataset appears atomically; an existing ``out`` is refused
    unless ``overwrite``.

    Args:
        inputs: MCAP files, directories or globs.
        topic_map: a :class:`TopicMap` or the path of its YAML/JSON.
        out: dataset root to create.
        fps: frame rate of the output grid.
        task: task text for every episode (default: the file's ``episode``
            metadata ``task_text``).
        skip_bad: ingest the good files and report the bad ones.
        overwrite: replace an existing dataset at ``out``.
        progress: show a rich progress bar on stderr.
        use_videos: store cameras as MP4 videos instead of PNG images.

    Returns:
        The :class:`IngestReport` (also stored in ``meta/csdw_ingest.json``).

    Raises:
        McapIngestError: a bad file (without ``skip_bad``), or no episode at all.
        OutputExistsError: ``out`` exists and ``overwrite`` is False.
    """
    started = time.perf_counter()
    if not isinstance(fps, int) or isinstance(fps, bool) or fps <= 0:
        raise IngestError(f"fps must be a positive integer, got {fps!r}", field="fps")
    tmap = topic_map if isinstance(topic_map, TopicMap) else load_topic_map(topic_map)
    files = resolve_inputs(inputs)
    out = Path(out)
    report = IngestReport(source_kind="mcap", output=str(out), fps=fps)
    total = sum(f.stat().st_size for f in files)
    with (
        ingest_output(out, overwrite=overwrite) as tmp,
        DatasetSink(tmp, fps, use_videos=use_videos, robot_type=tmap.robot_type) as sink,
        progress_bar(f"ingest {len(files)} file(s), bytes", total, enabled=progress) as bar,
    ):
        done = [0]

        def advance(n: int) -> None:
            done[0] += n
            bar(n)

        tally: ActivityTally | None = None
        pairing = None
        for k, path in enumerate(files):
            bar(0, status=path.name)
            done_before = path.stat().st_size
            try:
                rec = read_recording(path, tmap, on_bytes=advance)
                report.sources.append(
                    SourceFile(
                        name=path.name, path=str(path), sha256=rec.sha256, size_bytes=rec.size_bytes
                    )
                )
                report.num_messages += rec.num_messages
                episodes = build_episodes(rec, tmap, fps)
            except McapIngestError as exc:
                if not skip_bad:
                    raise
                report.sources.append(
                    SourceFile(name=path.name, path=str(path), size_bytes=done_before)
                )
                report.episodes.append(_rejected(path.name, exc))
                continue
            finally:
                upto = sum(f.stat().st_size for f in files[: k + 1])
                if upto > done[0]:  # a rejected file's unread bytes
                    advance(upto - done[0])
            ep_task = _task_of(rec.metadata, task)
            for ep in episodes:
                feats = _features(ep, rec.images, tmap, use_videos)
                arrays = {ACTION: ep.action, OBS_STATE: ep.state, **ep.extras}
                dtypes = {ACTION: "float32", OBS_STATE: "float32"}
                dtypes.update({n: tmap.extras[n].dtype for n in ep.extras})
                if ep.environment_state is not None:
                    arrays[OBS_ENV_STATE] = ep.environment_state
                    dtypes[OBS_ENV_STATE] = "float32"
                images = iter_frame_images(path, tmap, ep.image_picks) if ep.image_picks else None
                try:
                    index = sink.write_episode(
                        feats,
                        iter_frames(arrays, dtypes, images),
                        ep_task,
                        file=path,
                        episode=ep.segment,
                    )
                except McapIngestError as exc:
                    if not skip_bad:
                        raise
                    report.episodes.append(_rejected(path.name, exc, ep.segment))
                    continue
                if tally is None:
                    pairing = _pair_by_name(ep.action_names, ep.state_names)
                    report.unpaired = pairing is None
                    tally = ActivityTally(pairing.names if pairing else [])
                if pairing is not None:
                    tally.add(*pairing.select(ep.action, ep.state))
                report.episodes.append(
                    EpisodeEntry(
                        source=path.name,
                        segment=ep.segment,
                        status="kept",
                        episode_index=index,
                        num_frames=ep.num_frames,
                        duration_s=ep.duration_s,
                        t_start_ns=int(ep.times_ns[0]),
                        task=ep_task,
                        seed=_seed_of(rec.metadata),
                    )
                )
        if not report.kept:
            raise McapIngestError(
                f"no episode could be ingested from {len(files)} file(s); "
                + "; ".join(e.reason or "" for e in report.rejected[:3]),
                kind=E.EMPTY_EPISODE,
                file=files[0] if len(files) == 1 else None,
            )
        report.inactive_channels = tally.inactive() if tally is not None else []
        report.seconds = time.perf_counter() - started
        meta = {
            "source_kind": "mcap",
            "sources": [s.model_dump(mode="json") for s in report.sources],
            "topic_map": tmap.model_dump(mode="json"),
            "grippers": list(tmap.grippers),
            "fps": fps,
        }
        sink.finalize(meta, report)
    return report
