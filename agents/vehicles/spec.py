"""`--vehicle` as text: "sim", or "mavlink:" and a link in MAVSDK's URL forms, turned into pymavlink's.

* `mavlink:udp://HOST:PORT` listens on HOST:PORT (MAVSDK's `udp://`, pymavlink's `udpin:`): where
  PX4 SITL and `swarm sitl` send (14540 + instance), and where an autopilot's telemetry stream lands.
* `mavlink:udpin://HOST:PORT` is the same; `mavlink:udpout://HOST:PORT` sends to the autopilot's
  own port first and is answered there.
* `mavlink:serial:///dev/ttyX:BAUD` is a serial port (a companion computer wired to TELEM2), BAUD
  from 1200 to 4000000 (since 0.4.0 a rate outside it is refused here: 0 would hang the line up).

Nothing here opens anything; a bad text is a ValueError that names the forms.
"""

from __future__ import annotations

import re
from typing import Literal, NamedTuple

FORMS = "sim, mavlink:udp://HOST:PORT, mavlink:udpin://HOST:PORT, mavlink:udpout://HOST:PORT or " \
        "mavlink:serial:///dev/DEVICE:BAUD"  # fmt: skip
_NET = re.compile(r"^mavlink:(udp|udpin|udpout)://([A-Za-z0-9.\-]+):(\d{1,5})$")
_SERIAL = re.compile(r"^mavlink:serial://(/[^:]+):(\d{1,8})$")
BAUD_MIN, BAUD_MAX = 1200, 4_000_000  # a serial link's rates: ArduPilot's SERIALn_BAUD spans 1200 to 2 Mbaud


class VehicleSpec(NamedTuple):
    """What `--vehicle` names: the kind, and for MAVLink the pymavlink connection string and the baud rate."""

    kind: Literal["sim", "mavlink"]
    device: str = ""  # pymavlink's: "udpin:127.0.0.1:14540", "udpout:...", or a serial device path
    baud: int = 57600
    text: str = "sim"


def parse_vehicle(text: str) -> VehicleSpec:
    """The `VehicleSpec` of `text`; ValueError naming the accepted forms."""
    text = text.strip()
    if text == "sim":
        return VehicleSpec("sim")
    m = _NET.match(text)
    if m:
        scheme, host, port = m.group(1), m.group(2), int(m.group(3))
        if not 1 <= port <= 65535:
            raise ValueError(f"vehicle {text!r}: port {port} is not 1 to 65535")
        way = "udpout" if scheme == "udpout" else "udpin"
        return VehicleSpec("mavlink", f"{way}:{host}:{port}", text=text)
    m = _SERIAL.match(text)
    if m:
        baud = int(m.group(2))
        if not BAUD_MIN <= baud <= BAUD_MAX:  # 0 would hang the line up (B0), not set a rate
            raise ValueError(f"vehicle {text!r}: baud rate {baud} is not {BAUD_MIN} to {BAUD_MAX} "
                             "(PX4's TELEM2 to a companion: 921600; ArduPilot's default: 57600)")  # fmt: skip
        return VehicleSpec("mavlink", m.group(1), baud, text=text)
    raise ValueError(f"vehicle {text!r}: expected {FORMS}")
