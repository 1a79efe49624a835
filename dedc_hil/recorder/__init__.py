"""Recorder room: MCAP schemas, one sink interface (the log writer, sync and threaded, and
the live view in `recorder.live`) and the reader."""

from dedc_hil.recorder.encoding import encode_json
from dedc_hil.recorder.reader import (
    CanFrame,
    Cycles,
    FileStatus,
    LogData,
    LogEvent,
    LogScan,
    Truth,
    iter_can,
    iter_cycles,
    iter_truth,
    read_can,
    read_events,
    read_log,
    read_metadata,
    read_truth,
    resolve_paths,
)
from dedc_hil.recorder.schemas import LogLevel
from dedc_hil.recorder.sink import RecordSink, Tee
from dedc_hil.recorder.writer import McapLog, RecorderState, ThreadedRecorder

__all__ = [
    "CanFrame",
    "Cycles",
    "FileStatus",
    "LogData",
    "LogEvent",
    "LogLevel",
    "LogScan",
    "McapLog",
    "RecordSink",
    "RecorderState",
    "Tee",
    "ThreadedRecorder",
    "Truth",
    "encode_json",
    "iter_can",
    "iter_cycles",
    "iter_truth",
    "read_can",
    "read_events",
    "read_log",
    "read_metadata",
    "read_truth",
    "resolve_paths",
]
