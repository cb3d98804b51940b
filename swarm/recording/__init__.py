"""Fleet recordings: MCAP files and a live Foxglove view of the wire (docs/recording.md).

`Recorder` takes every wire sample (state, liveliness, command, obstacle) and writes it to its sinks:
`McapSink` (a file) and `live.LiveSink` (a Foxglove WebSocket server). `open_recording` reads a
file back; `to_runlog` rebuilds the `swarm.scoring.runlog.RunLog` that plots and metrics use.
"""

from swarm.recording.reader import (
    RecordedSample,
    RecordingError,
    RecordingFile,
    Sample,
    open_recording,
    to_recording,
    to_runlog,
)
from swarm.recording.writer import McapSink, Recorder

__all__ = [
    "McapSink",
    "RecordedSample",
    "Recorder",
    "RecordingError",
    "RecordingFile",
    "Sample",
    "open_recording",
    "to_recording",
    "to_runlog",
]
