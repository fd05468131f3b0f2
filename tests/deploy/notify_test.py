#!/usr/bin/python3
"""The services speak systemd's notify protocol as their Type=notify units expect: each program,
started as systemd starts it (NOTIFY_SOCKET naming an AF_UNIX datagram socket this test binds in
a temp dir, WATCHDOG_USEC where the unit has WatchdogSec=), sends READY=1 once it serves,
WATCHDOG=1 pings from its work loop where it has a watchdog, and STOPPING=1 on SIGTERM, then
exits 0. Loopback DDS with a discovery Tag of its own; ports picked by the OS.

Usage: notify_test.py SOURCE_DIR BIN_DIR
"""
import os
import pathlib
import signal
import socket
import subprocess
import sys
import tempfile
import time

WATCHDOG_USEC = 400_000  # pings due every 100 ms: several arrive within the deadline below


def run_one(name, argv, env, workdir, watchdog):
    """The problems of one program's run, as strings."""
    sock_path = os.path.join(workdir, f"notify-{name}")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(sock_path)
    sock.settimeout(0.2)
    child_env = dict(env, NOTIFY_SOCKET=sock_path)
    if watchdog:
        child_env["WATCHDOG_USEC"] = str(WATCHDOG_USEC)
    log = open(os.path.join(workdir, f"{name}.log"), "wb")
    proc = subprocess.Popen(argv, env=child_env, stdout=log, stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL)
    messages = []

    def wait_for(pred, seconds):
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            if pred():
                return True
            try:
                messages.append(sock.recv(4096).decode())
            except socket.timeout:
                if proc.poll() is not None and not pred():
                    return pred()
        return pred()

    problems = []
    try:
        if not wait_for(lambda: any(m.startswith("READY=1") for m in messages), 20):
            problems.append(f"{name}: no READY=1 (exit {proc.poll()})")
        # An HTTP service is ready when it listens: its port (in STATUS) accepts at once.
        for m in messages:
            if m.startswith("READY=1") and "serving on port " in m:
                port = int(m.rsplit("serving on port ", 1)[1].split()[0])
                try:
                    socket.create_connection(("127.0.0.1", port), timeout=2).close()
                except OSError as e:
                    problems.append(f"{name}: READY=1 but port {port} refuses: {e}")
        if watchdog and not wait_for(lambda: sum(m == "WATCHDOG=1" for m in messages) >= 3, 10):
            problems.append(f"{name}: fewer than 3 WATCHDOG=1 pings")
        if not watchdog and any(m == "WATCHDOG=1" for m in messages):
            problems.append(f"{name}: WATCHDOG=1 without WATCHDOG_USEC")
        proc.send_signal(signal.SIGTERM)
        if not wait_for(lambda: "STOPPING=1" in messages, 20):
            problems.append(f"{name}: no STOPPING=1 after SIGTERM")
        try:
            rc = proc.wait(timeout=20)
            if rc != 0:
                problems.append(f"{name}: exit status {rc} after SIGTERM")
        except subprocess.TimeoutExpired:
            problems.append(f"{name}: still running 20 s after SIGTERM")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        sock.close()
        log.close()
    if problems:
        problems.append(f"{name}: messages {messages}; its output:\n"
                        + pathlib.Path(workdir, f"{name}.log").read_text(errors="replace")[-2000:])
    else:
        print(f"ok   {name}: {', '.join(sorted(set(m.split(chr(10))[0] for m in messages)))}")
    return problems


def main():
    if len(sys.argv) != 3:
        print(__doc__, file=sys.stderr)
        return 2
    src, bin_dir = pathlib.Path(sys.argv[1]), pathlib.Path(sys.argv[2])
    dds = str(src / "deploy/dds/loopback.xml")
    with tempfile.TemporaryDirectory(prefix="erz-notify-") as work:
        env = {k: v for k, v in os.environ.items()
               if k not in ("NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID")}
        env["ERZ_DDS_TAG"] = f"notify-test-{os.getpid()}"
        data = os.path.join(work, "data")
        os.makedirs(os.path.join(data, "registry"))
        runs = [
            ("ingest", [bin_dir / "ingest", "--data", data, "--dds-config", dds], True),
            ("edge-agent", [bin_dir / "edge-agent", "--robot-id", "rover-0", "--sdk-url",
                            "http://127.0.0.1:9", "--spool", os.path.join(work, "spool"),
                            "--dds-config", dds], True),
            ("registry", [bin_dir / "registry", "--data", os.path.join(data, "registry"),
                          "--port", "0", "--dds-config", dds], False),
            ("fleetd", [bin_dir / "fleetd", "--data", data, "--port", "0", "--dds-config", dds],
             False),
            ("worker", [bin_dir / "worker", "--data", data, "--no-schedule"], False),
        ]
        problems = []
        for name, argv, watchdog in runs:
            problems += run_one(name, [str(a) for a in argv], env, work, watchdog)
    for p in problems:
        print(f"FAIL {p}", file=sys.stderr)
    if problems:
        return 1
    print(f"all {len(runs)} programs sent READY=1 and STOPPING=1, the watched ones WATCHDOG=1")
    return 0


if __name__ == "__main__":
    sys.exit(main())
