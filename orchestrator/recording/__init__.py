"""The MCAP recording of a run (docs/recording.md): `Recorder` writes it, `read_recording`
reads it into numpy arrays by topic and field, `recover` salvages a killed run's `.part` file."""

from orchestrator.recording.reader import read_json_metadata, read_recording
from orchestrator.recording.recover import recover
from orchestrator.recording.writer import Recorder, RecordingError, json_metadata

__all__ = [
    "Recorder",
    "RecordingError",
    "json_metadata",
    "read_json_metadata",
    "read_recording",
    "recover",
]
