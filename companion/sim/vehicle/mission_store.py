"""Vehicle side of the MAVLink mission protocol (upload, download, clear) for the simulator.

Sources: mavlink-devguide ``services/mission.md`` and reference/autopilot-and-ecosystem.md
sections 3.1-3.5 and "Observed ArduCopter SITL behaviour". The vehicle drives uploads: on
``MISSION_COUNT`` it requests item 0, 1, ... with the personality's request message (PX4
``MISSION_REQUEST_INT``; ArduCopter ``MISSION_REQUEST``, as observed), re-requests a missing item
every ``mission_retry_s`` and cancels (``MISSION_ACK OPERATION_CANCELLED``) after
``mission_timeout_s`` without progress. Downloads answer ``MISSION_REQUEST_LIST`` with
``MISSION_COUNT`` and each ``MISSION_REQUEST_INT``/``MISSION_REQUEST`` with the matching item
message; ``MISSION_CLEAR_ALL`` clears.

Personality quirks implemented here:
* PX4 uploads are atomic (the new plan replaces the old one only when complete), refuse frames
  other than 0/2/3/5/6 (terrain 10/11 -> ``UNSUPPORTED_FRAME``) and stop at the first error ACK;
  an item with a sequence number beyond the one requested ends the upload with
  ``INVALID_SEQUENCE``; an older (duplicate) item is ignored.
* ArduCopter uploads are not atomic (items are written as they arrive; a failed upload leaves a
  mixed plan), an unexpected sequence number is NACKed with ``INVALID_SEQUENCE`` without ending
  the upload, seq 0 is home (the uploaded seq 0 is kept but read back as the current home),
  params and altitudes come back rounded (``Personality.store_item_fields``), and a clear is
  refused (``MAV_MISSION_ERROR``) while the mission runs in AUTO.
* If the final ``MISSION_ACK`` of an upload was lost, the client resends the last item; the
  vehicle answers it with the same ACK again (both firmwares tolerate this retry).

Pure state machine: messages in, pymavlink message objects out; no sockets, no asyncio; time is
passed in (simulated seconds).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.sim.vehicle.personality import Personality

__all__ = ["MissionItem", "MissionStore", "GLOBAL_FRAMES", "LOCAL_FRAMES"]

M = mavlink
GLOBAL_FRAMES = frozenset({0, 3, 5, 6, 10, 11})
LOCAL_FRAMES = frozenset({1, 4, 7, 8, 9, 20, 21})
# Commands the simulated firmwares store (others -> MAV_MISSION_UNSUPPORTED).
KNOWN_COMMANDS = frozenset(
    {16, 17, 18, 19, 20, 21, 22, 31, 82, 84, 85, 93, 112, 113, 114, 115, 177, 178, 179, 183,
     184, 189, 195, 197, 200, 201, 203, 205, 206, 214, 2000, 2500, 2501, 3000, 3001, 5000, 5001,
     5002, 5003, 5004, 5100}
)  # fmt: skip

Partner = tuple[Any, int, int]  # (link, sysid, compid)


@dataclass(frozen=True, slots=True)
class MissionItem:
    """One stored plan item, in ``MISSION_ITEM_INT`` units (x/y = deg*1e7 or m*1e4)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: float
    y: float
    z: float
    mission_type: int = 0

    @property
    def lat_deg(self) -> float:
        return self.x / 1e7

    @property
    def lon_deg(self) -> float:
        return self.y / 1e7

    @classmethod
    def from_msg(cls, msg: Any) -> MissionItem:
        """From a ``MISSION_ITEM_INT`` or a float ``MISSION_ITEM``."""
        x, y = float(msg.x), float(msg.y)
        if msg.get_type() == "MISSION_ITEM":
            if msg.frame in GLOBAL_FRAMES:
                x, y = round(x * 1e7), round(y * 1e7)
            elif msg.frame in LOCAL_FRAMES:
                x, y = round(x * 1e4), round(y * 1e4)
        return cls(
            seq=int(msg.seq),
            frame=int(msg.frame),
            command=int(msg.command),
            current=int(msg.current),
            autocontinue=int(msg.autocontinue),
            param1=float(msg.param1),
            param2=float(msg.param2),
            param3=float(msg.param3),
            param4=float(msg.param4),
            x=x,
            y=y,
            z=float(msg.z),
            mission_type=int(getattr(msg, "mission_type", 0) or 0),
        )

    def to_msg_int(self, target_system: int, target_component: int) -> Any:
        return M.MAVLink_mission_item_int_message(
            target_system, target_component, self.seq, self.frame, self.command, self.current,
            self.autocontinue, self.param1, self.param2, self.param3, self.param4,
            int(round(self.x)), int(round(self.y)), self.z, self.mission_type,
        )  # fmt: skip

    def to_msg_float(self, target_system: int, target_component: int) -> Any:
        x, y = self.x, self.y
        if self.frame in GLOBAL_FRAMES:
            x, y = x / 1e7, y / 1e7
        elif self.frame in LOCAL_FRAMES:
            x, y = x / 1e4, y / 1e4
        return M.MAVLink_mission_item_message(
            target_system, target_component, self.seq, self.frame, self.command, self.current,
            self.autocontinue, self.param1, self.param2, self.param3, self.param4, x, y, self.z,
            self.mission_type,
        )  # fmt: skip


@dataclass(slots=True)
class _Upload:
    partner: Partner
    mission_type: int
    count: int
    next_seq: int
    buffer: list[MissionItem]
    last_progress_s: float
    last_request_s: float


class MissionStore:
    """Stored plans per ``mission_type`` and the vehicle-side transfer state machine."""

    def __init__(
        self,
        personality: Personality,
        home_item: Callable[[], MissionItem],
        mission_running: Callable[[], bool] = lambda: False,
        on_changed: Callable[[int], None] = lambda mission_type: None,
    ) -> None:
        self.personality = personality
        self._home_item = home_item
        self._mission_running = mission_running
        self._on_changed = on_changed
        self.plans: dict[int, list[MissionItem]] = {0: [], 1: [], 2: []}
        self._upload: _Upload | None = None
        self._last_done: tuple[Partner, int, int, float] | None = None  # partner, type, seq, t
        self.stats = {"uploads": 0, "downloads": 0, "rerequests": 0, "cancelled": 0}

    # ----------------------------------------------------------------- views
    def items(self, mission_type: int = 0) -> list[MissionItem]:
        """The plan as a client would download it (ArduPilot: seq 0 = current home)."""
        plan = list(self.plans.get(mission_type, []))
        if self.personality.seq0_is_home and mission_type == 0:
            home = self._home_item()
            if plan:
                plan[0] = replace(home, seq=0)
            else:
                plan = [replace(home, seq=0)]
        return plan

    @property
    def mission(self) -> list[MissionItem]:
        return self.items(0)

    @property
    def busy(self) -> bool:
        return self._upload is not None

    def clear(self, mission_type: int = 0) -> None:
        self.plans[mission_type] = []
        self._on_changed(mission_type)

    # ----------------------------------------------------------------- protocol
    def handle(
        self, msg: Any, partner: Partner, sysid: int, compid: int, now_s: float
    ) -> list[Any]:
        """Process one mission-protocol message from ``partner``; returns replies to it."""
        t = msg.get_type()
        mtype = int(getattr(msg, "mission_type", 0) or 0)
        if t == "MISSION_COUNT":
            return self._on_count(msg, partner, sysid, compid, mtype, now_s)
        if t in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            return self._on_item(msg, partner, sysid, compid, mtype, now_s)
        if t == "MISSION_REQUEST_LIST":
            if mtype not in self.personality.mission_types:
                return [self._ack(sysid, compid, M.MAV_MISSION_UNSUPPORTED, mtype)]
            self.stats["downloads"] += 1
            return [M.MAVLink_mission_count_message(sysid, compid, len(self.items(mtype)), mtype)]
        if t in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            plan = self.items(mtype)
            if not 0 <= msg.seq < len(plan):
                return [self._ack(sysid, compid, M.MAV_MISSION_INVALID_SEQUENCE, mtype)]
            item = plan[msg.seq]
            if t == "MISSION_REQUEST_INT":
                return [item.to_msg_int(sysid, compid)]
            return [item.to_msg_float(sysid, compid)]
        if t == "MISSION_CLEAR_ALL":
            types = (0, 1, 2) if mtype == M.MAV_MISSION_TYPE_ALL else (mtype,)
            if not self.personality.atomic_upload and 0 in types and self._mission_running():
                return [self._ack(sysid, compid, M.MAV_MISSION_ERROR, mtype)]
            for mt in types:
                self.clear(mt)
            return [self._ack(sysid, compid, M.MAV_MISSION_ACCEPTED, mtype)]
        if t == "MISSION_ACK":
            up = self._upload
            if up is not None and up.partner == partner and msg.type != M.MAV_MISSION_ACCEPTED:
                self._upload = None  # client cancelled the upload
                self.stats["cancelled"] += 1
            return []
        return []

    def tick(self, now_s: float) -> list[tuple[Partner, Any]]:
        """Re-requests and timeouts of a running upload: ``[(partner, message), ...]``."""
        up = self._upload
        if up is None:
            return []
        sysid, compid = _partner_ids(up.partner)
        if now_s - up.last_progress_s > self.personality.mission_timeout_s:
            self._upload = None
            self.stats["cancelled"] += 1
            ack = self._ack(sysid, compid, M.MAV_MISSION_OPERATION_CANCELLED, up.mission_type)
            return [(up.partner, ack)]
        if now_s - up.last_request_s >= self.personality.mission_retry_s:
            up.last_request_s = now_s
            self.stats["rerequests"] += 1
            return [(up.partner, self._request(up, sysid, compid))]
        return []

    # ----------------------------------------------------------------- internals
    def _ack(self, sysid: int, compid: int, result: int, mtype: int) -> Any:
        return M.MAVLink_mission_ack_message(sysid, compid, result, mtype)

    def _request(self, up: _Upload, sysid: int, compid: int) -> Any:
        if self.personality.upload_request_msg == "MISSION_REQUEST_INT":
            return M.MAVLink_mission_request_int_message(
                sysid, compid, up.next_seq, up.mission_type
            )
        return M.MAVLink_mission_request_message(sysid, compid, up.next_seq, up.mission_type)

    def _on_count(
        self, msg: Any, partner: Partner, sysid: int, compid: int, mtype: int, now_s: float
    ) -> list[Any]:
        if mtype not in self.personality.mission_types:
            return [self._ack(sysid, compid, M.MAV_MISSION_UNSUPPORTED, mtype)]
        count = int(msg.count)
        if count > self.personality.mission_capacity:
            return [self._ack(sysid, compid, M.MAV_MISSION_NO_SPACE, mtype)]
        self._last_done = None
        if count == 0:
            self._upload = None
            self.clear(mtype)
            return [self._ack(sysid, compid, M.MAV_MISSION_ACCEPTED, mtype)]
        up = _Upload(partner, mtype, count, 0, [], now_s, now_s)
        self._upload = up
        return [self._request(up, sysid, compid)]

    def _on_item(
        self, msg: Any, partner: Partner, sysid: int, compid: int, mtype: int, now_s: float
    ) -> list[Any]:
        up = self._upload
        if up is None or up.partner != partner or up.mission_type != mtype:
            done = self._last_done
            if (
                up is None
                and done is not None
                and done[0] == partner
                and done[1] == mtype
                and done[2] == msg.seq
            ):
                return [self._ack(sysid, compid, M.MAV_MISSION_ACCEPTED, mtype)]
            return []
        p = self.personality
        if msg.seq != up.next_seq:
            if p.atomic_upload:
                if msg.seq < up.next_seq:
                    return []  # duplicate of an item already stored
                self._upload = None
                return [self._ack(sysid, compid, M.MAV_MISSION_INVALID_SEQUENCE, mtype)]
            return [self._ack(sysid, compid, M.MAV_MISSION_INVALID_SEQUENCE, mtype)]
        item = MissionItem.from_msg(msg)
        item = replace(item, mission_type=mtype)
        error = self._check(item)
        if error is not None:
            if p.atomic_upload:
                self._upload = None
            return [self._ack(sysid, compid, error, mtype)]
        params, z = p.store_item_fields(
            item.frame, item.command, (item.param1, item.param2, item.param3, item.param4), item.z
        )
        item = replace(item, param1=params[0], param2=params[1], param3=params[2],
                       param4=params[3], z=z)  # fmt: skip
        if p.atomic_upload:
            up.buffer.append(item)
        else:
            plan = self.plans[mtype]
            if item.seq < len(plan):
                plan[item.seq] = item
            else:
                plan.append(item)
        up.next_seq += 1
        up.last_progress_s = now_s
        up.last_request_s = now_s
        if up.next_seq >= up.count:
            if p.atomic_upload:
                self.plans[mtype] = up.buffer
            else:
                del self.plans[mtype][up.count :]
            self._upload = None
            self._last_done = (partner, mtype, up.count - 1, now_s)
            self.stats["uploads"] += 1
            self._on_changed(mtype)
            return [self._ack(sysid, compid, M.MAV_MISSION_ACCEPTED, mtype)]
        return [self._request(up, sysid, compid)]

    def _check(self, item: MissionItem) -> int | None:
        p = self.personality
        if item.command not in KNOWN_COMMANDS:
            return M.MAV_MISSION_UNSUPPORTED
        if not p.mission_frame_ok(item.frame):
            return M.MAV_MISSION_UNSUPPORTED_FRAME
        if item.frame in GLOBAL_FRAMES and item.command in (16, 17, 18, 19, 21, 22, 31):
            lat, lon = item.lat_deg, item.lon_deg
            is_home_slot = p.seq0_is_home and item.seq == 0
            if not is_home_slot and not (-90.0 <= lat <= 90.0):
                return M.MAV_MISSION_INVALID_PARAM5_X
            if not is_home_slot and not (-180.0 <= lon <= 180.0):
                return M.MAV_MISSION_INVALID_PARAM6_Y
        return None


def _partner_ids(partner: Partner) -> tuple[int, int]:
    return int(partner[1]), int(partner[2])
