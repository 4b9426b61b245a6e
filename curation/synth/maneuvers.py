"""Ground-truth manoeuvre labels written to the ``maneuver`` column."""

from __future__ import annotations

__all__ = ["MANEUVERS", "CODE", "RARE", "PRIORITY"]

#: All labels, in a fixed order (codes are indices into this tuple).
MANEUVERS: tuple[str, ...] = (
    "straight",         # cruising on a straight urban road
    "curve",            # following a curved road segment
    "left_turn",        # left turn at a signalised / stop-controlled intersection
    "right_turn",       # right turn at a signalised / stop-controlled intersection
    "roundabout",       # entering, circulating and leaving a roundabout
    "lane_change",      # lateral offset manoeuvre to the adjacent lane
    "highway",          # cruising on the ring highway (straights and bends)
    "ramp",             # on/off ramp or cloverleaf loop of an interchange
    "stopped",          # standing still in traffic: red light, stop sign, queue, curb stop
    "stop_and_go",      # congestion episode (creeping, repeated stops)
    "parking",          # low-speed driving in a parking lot, into / out of a stall
    "parked",           # standing in the lot with the engine on (logging)
    "u_turn",           # U-turn at an intersection or around a roundabout
    "hard_brake",       # longitudinal deceleration harder than 4 m/s^2
    "reverse_parking",  # reversing out of a parking stall
)
CODE: dict[str, int] = {m: i for i, m in enumerate(MANEUVERS)}

#: The rare tail whose frequencies are configurable.
RARE: tuple[str, ...] = ("u_turn", "hard_brake", "reverse_parking")

#: Which label wins when several apply to one sample (first wins).
PRIORITY: tuple[str, ...] = (
    "hard_brake", "reverse_parking", "parked", "parking", "u_turn", "stop_and_go",
    "stopped", "roundabout", "left_turn", "right_turn", "ramp", "lane_change",
    "highway", "curve", "straight",
)
