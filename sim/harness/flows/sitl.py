"""``tricopter sitl`` for a flow: free ports (never the defaults), a ULog folder, stopped by its own pid."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

from sim.harness.mavlink_testing import free_udp_port

ROOT = Path(__file__).resolve().parents[3]


class FlowSitl:
    """The two-process SITL with every default on (noise, wind, parameter errors) and a ULog folder."""

    def __init__(self, folder: Path, seed: int, speed: str = "max", params: dict | None = None) -> None:
        folder.mkdir(parents=True, exist_ok=True)
        self.folder = folder
        self.gcs_port, self.api_port = free_udp_port(), free_udp_port()
        self.report_path = folder / "report.json"
        self._log = open(folder / "sitl.log", "w")  # noqa: SIM115 - closed in stop()
        cmd = [sys.executable, "-m", "sim.harness.cli", "sitl", "--speed", speed, "--seed", str(seed),
               "--duration", "900", "--log-dir", str(folder / "ulog"), "--report", str(self.report_path),
               "--gcs-port", str(self.gcs_port), "--api-port", str(self.api_port),
               "--gcs-listen", str(free_udp_port()), "--api-listen", str(free_udp_port())]
        for name, value in (params or {}).items():
            cmd += ["--param", f"{name}={value}"]
        self.proc = subprocess.Popen(cmd, cwd=ROOT, stdout=self._log, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, start_new_session=True)

    def stop(self) -> dict:
        """SIGTERM (a clean stop writes the reports), SIGKILL to its own process group after 60 s."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(60)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(10)
        self._log.close()
        try:
            return json.loads(self.report_path.read_text())
        except (OSError, ValueError):
            return {}

    def ulog(self) -> Path | None:
        files = sorted((self.folder / "ulog").rglob("*.ulg"), key=lambda p: p.stat().st_size)
        return files[-1] if files else None


def run_client(module: str, *args: str, timeout: float) -> dict:
    """Run a client script (``sim.harness.flows.clients.<module>``) in its own process; its RESULT line.
    Raises RuntimeError with the client's output tail when it fails."""
    r = subprocess.run([sys.executable, "-m", f"sim.harness.flows.clients.{module}", *args], cwd=ROOT,
                       capture_output=True, text=True, timeout=timeout, stdin=subprocess.DEVNULL)
    if r.returncode != 0 or "RESULT" not in r.stdout:
        tail = f"{r.stdout[-2000:]}\n{r.stderr[-3000:]}"
        raise RuntimeError(f"client {module} failed (rc {r.returncode}):\n{tail}")
    return json.loads(r.stdout.split("RESULT", 1)[1])
