"""``companion sim-vehicle`` runs, prints its address, serves and stops on SIGTERM."""

from __future__ import annotations

import asyncio
import re
import signal
import sys

from simvehicle_harness import UdpClient

from companion.cli import main


async def test_cli_serves_and_stops_on_sigterm() -> None:
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "companion", "sim-vehicle", "--autopilot", "ardupilot",
        "--listen", "udpin:127.0.0.1:0", "--count", "2", "--speedup", "4", "--sysid", "5",
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE,
    )  # fmt: skip
    assert proc.stdout is not None
    try:
        lines = [(await asyncio.wait_for(proc.stdout.readline(), 20)).decode() for _ in range(2)]
        ports = [int(re.search(r"udpout:127\.0\.0\.1:(\d+)", ln).group(1)) for ln in lines]  # type: ignore[union-attr]
        assert "sysid 5" in lines[0] and "sysid 6" in lines[1]
        client = await UdpClient().connect_udp(ports[1])
        client.heartbeat()
        hb = await client.recv("HEARTBEAT", 10)
        assert hb.get_srcSystem() == 6 and hb.custom_mode == 0  # STABILIZE
        await client.close()
    finally:
        proc.send_signal(signal.SIGTERM)
        out, err = await asyncio.wait_for(proc.communicate(), 20)
    assert proc.returncode == 0, err.decode()
    assert b"stopped" in out


def test_cli_errors_are_one_line(capsys, tmp_path) -> None:  # type: ignore[no-untyped-def]
    assert main(["sim-vehicle", "--listen", "serial:/dev/ttyS0"]) == 2
    assert main(["sim-vehicle", "--home", "1,2"]) == 2
    bad = tmp_path / "key"
    bad.write_bytes(b"123")
    assert main(["sim-vehicle", "--signing-key", str(bad)]) == 2
    assert main(["sim-vehicle", "--param", "NOPE=1", "--listen", "udpin:127.0.0.1:0"]) == 2
    err = capsys.readouterr().err
    assert err.count("companion: error:") == 4
