"""What a run checks around its recording: the file-size limit before it starts, the file after it.

``hil.launch`` calls these; they are kept apart so that the composition root stays small.

Decisions taken here:

* A finite file-size limit (``ulimit -f``, RLIMIT_FSIZE) below what a start writes (the largest
  shared-memory ring, whose ``ftruncate`` the limit also bounds, plus ``START_WRITE_MARGIN_BYTES``
  for the recording's first chunks) is a config error before anything starts (exit 2): without
  this check the start failed half-way with ``OSError: [Errno 27] File too large`` and the
  resource tracker's traceback. A larger finite limit is accepted; meeting it mid-run is then the
  same as a full disk.
* A recording that holds fewer samples than the loop pushed (a full disk, a file-size limit, a
  write error: the sidecar finishes the file at its last complete chunk and telemetry goes on)
  ends the run with exit status 4, the recording/telemetry failure status, and one line saying
  how many samples the file kept. Samples the ring dropped are not counted against the file (the
  run already says how many it dropped).
* A recording left by a start that failed (the sidecar did not come up: nothing of the run was
  recorded) is removed, unless the file was there before the start: a file the run did not
  create is never touched.
"""
from __future__ import annotations

import os
import resource
from pathlib import Path

from hil.errors import ConfigError

#: what a start writes into the recording before its first samples are flushed, at most, bytes
START_WRITE_MARGIN_BYTES = 1 << 20


def check_file_size_limit(rig_path: str, need_bytes: int) -> None:
    """Refuse a file-size limit that a start would meet.

    Args:
        rig_path: the rig file, for the message.
        need_bytes: the largest file the start writes (a shared-memory ring), bytes.

    Raises:
        ConfigError: RLIMIT_FSIZE is finite and below ``need_bytes + START_WRITE_MARGIN_BYTES``.
    """
    soft, _hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    need = need_bytes + START_WRITE_MARGIN_BYTES
    if soft != resource.RLIM_INFINITY and soft < need:
        raise ConfigError(rig_path, "the file-size limit (ulimit -f, RLIMIT_FSIZE)", f"{soft} bytes",
                          f"unlimited (`ulimit -f unlimited`), or at least {need} bytes: the run's shared-memory "
                          f"rings and its recording are files")


def recording_shortfall(path: str, expected_samples: int) -> str | None:
    """Why the finished recording at ``path`` lacks samples, or None when it holds them all.

    Args:
        path: the recording.
        expected_samples: samples the loop pushed and the ring did not drop.
    """
    from mcap.reader import make_reader

    from hil.wire.schema import TELEMETRY_TOPIC

    try:
        with open(path, "rb") as fh:
            summary = make_reader(fh).get_summary()
    except Exception:  # noqa: BLE001 - the reader's errors come in many types
        # a summary cut off by the full disk: its last bytes read as a footer of any length
        # (seen: "FOOTER record has length 6200146069028864"); the samples are counted from the
        # front instead, as `hil recover` would keep them
        summary = None
    if summary is None or summary.statistics is None:
        try:
            held = _samples_from_the_front(path)
        except Exception as err:  # noqa: BLE001
            return f"it cannot be read back ({type(err).__name__}: {err})"
        return f"it holds {held} of the run's {expected_samples} samples and was not finished (no summary)"
    ids = [cid for cid, ch in summary.channels.items() if ch.topic == TELEMETRY_TOPIC]
    held = sum(summary.statistics.channel_message_counts.get(cid, 0) for cid in ids)
    if held < expected_samples:
        return f"it holds {held} of the run's {expected_samples} samples"
    return None


def _samples_from_the_front(path: str) -> int:
    """The /telemetry messages of the complete chunks of a recording without a readable summary."""
    from hil.telemetry.recorder import read_messages
    from hil.wire.schema import TELEMETRY_TOPIC

    return sum(1 for _ in read_messages(path, topics=[TELEMETRY_TOPIC]))


def existed(path: str | None) -> bool:
    """The recording's path is taken already (then a failed start leaves it alone)."""
    return path is not None and os.path.lexists(path)


def drop_unstarted_recording(path: str | None, was_there: bool) -> bool:
    """Remove what a failed start left at ``path`` (if the run created it); True if removed."""
    if path is None or was_there:
        return False
    try:
        Path(path).unlink()
    except FileNotFoundError:
        return False
    except OSError:
        return False  # not ours to fight over: the start's failure was already said
    return True
