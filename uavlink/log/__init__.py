"""The log room: MCAP logs of a run (docs/logs.md, docs/reference/mcap.md).

Each module does one job; callers import from them:

- :mod:`uavlink.log.writer`: :class:`~uavlink.log.writer.LogWriter` (JSON and raw channels
  with their schemas, metadata, attachments; a guarded fast path into mcap's writer) and the
  ``uavlink.run`` metadata record;
- :mod:`uavlink.log.parser`: the tolerant MCAP record reader (damaged logs, what was lost);
- :mod:`uavlink.log.reader`: the read API (``read_messages``, ``scan_log``, ``read_metadata``,
  ``read_run_metadata``, ``read_attachments``, ``LogError``);
- :mod:`uavlink.log.walk`: one pass over a log giving typed records per key kind, run
  metadata and the damage found, under one set of rules for bad payloads (report, verify
  and replay read logs through it);
- :mod:`uavlink.log.layout`: names a log is read by (``uavlink.run``, ``_invalid/``, the
  topics the writers derive);
- :mod:`uavlink.log.foxglove`, :mod:`uavlink.log.foxglove_writer`: Foxglove's messages and
  the decimated frames written into a log; :mod:`uavlink.log.mavlink_json`: decoded MAVLink
  channels.

The room imports only :mod:`uavlink.core` and :mod:`uavlink.bus` (tests/unit/test_import_graph.py).
"""
