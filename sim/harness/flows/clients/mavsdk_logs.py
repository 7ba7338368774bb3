"""MAVSDK's log_files plugin against the vehicle: the entries, then one log downloaded to a file.
Arguments: URL (a MAVSDK connection URL) ID OUT. The RESULT line holds the entries (id, date, size)
and the download's result and wall seconds."""

from __future__ import annotations

import sys
import threading
import time

from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.log_files import LogFiles, LogFilesResult

from sim.harness.flows.clients._mavsdk import result


def main() -> None:
    url, log_id, out = sys.argv[1], int(sys.argv[2]), sys.argv[3]
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    m.add_any_connection(url)
    s = m.first_autopilot(180.0)
    if s is None:
        raise SystemExit("no autopilot")
    lf = LogFiles(s)
    entries = lf.get_entries()
    done = threading.Event()
    final: dict = {}

    def progress(res, data, _ud) -> None:
        if res != LogFilesResult.NEXT:
            final["result"] = res.name
            done.set()

    entry = next(e for e in entries if e.id == log_id)
    t0 = time.monotonic()
    lf.download_log_file_async(entry, out, progress)
    done.wait(120.0)
    result({"entries": [[e.id, e.date, e.size_bytes] for e in entries], "download": final.get("result"),
            "seconds": time.monotonic() - t0})


if __name__ == "__main__":
    main()
