"""SUMO road networks built with netconvert from a scenario's segments.

A straight road becomes one SUMO edge per :class:`~wavebench.core.scenarios.Segment`, laid along the x axis
from x = 0, so SUMO's x coordinate *is* our reference-line position. A ring becomes a closed
circuit of :data:`RING_EDGES` edges shaped as arcs of one circle.

Why the edges carry an explicit ``length`` and the net is built without internal links: netconvert
otherwise adds a 0.10 m internal lane at every junction (even between collinear edges), and on a
ring it offsets the lane centre line 1.6 m outwards (half a lane width, ``spreadType="right"``),
so a 230 m ring came out as 4 x 59.83 + 4 x 0.15 = 239.9 m of lane. With ``spreadType="center"``,
an explicit ``length`` per edge and ``--no-internal-links`` the lanes add up to exactly the
scenario's length, which :func:`build_network` checks by reading the lanes back with sumolib.

A road with a grade profile is laid out in 3-D: nodes (and shape points at grade breakpoints)
carry their elevation as ``z``, so SUMO computes each vehicle's slope. The explicit ``length`` is
the run along x, so lane positions stay reference-line distances.
"""

from __future__ import annotations

import math
import subprocess
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from wavebench.core.scenarios import Scenario, elevation_at

#: Edges a ring is split into; more than one so SUMO has junctions to route a circular route over.
RING_EDGES = 4

#: Shape points per ring edge: enough that the drawn polyline is visually a circle.
_ARC_POINTS = 16

#: [m] tolerance on the total lane length netconvert produced (it writes lengths to 0.01 m).
LENGTH_TOLERANCE_M = 0.05


class NetworkError(RuntimeError):
    """netconvert failed, or produced lanes that do not match the scenario."""


@dataclass(frozen=True)
class Network:
    """A built SUMO network and how to map SUMO positions back to our reference line.

    Attributes:
        path: the ``.net.xml`` file.
        kind: ``"ring"`` or ``"road"``, as the scenario.
        edges: SUMO edge ids from upstream to downstream (around the circuit for a ring).
        offsets: [m] reference-line position of each edge's upstream end, by edge id.
        speed_limits: [m/s] speed limit of each edge, by edge id.
        lane_lengths: [m] length of every lane as netconvert wrote it, by lane id.
        lane_y: [m] lateral offset of each lane's centre from the reference line, by lane index
            (negative: right of it); 0 on a ring, whose single lane lies on the reference line.
        length: [m] total length along the reference line (circumference of a ring).
        lanes: lanes per edge.
    """

    path: Path
    kind: str
    edges: tuple[str, ...]
    offsets: dict[str, float]
    speed_limits: dict[str, float]
    lane_lengths: dict[str, float]
    lane_y: tuple[float, ...]
    length: float
    lanes: int

    @property
    def lane_length_total(self) -> float:
        """[m] summed length of the lanes of index 0: what a vehicle drives along the road."""
        return sum(self.lane_lengths[f"{e}_0"] for e in self.edges)


def _fmt(x: float) -> str:
    return f"{x:.4f}"


def _road_xml(scenario: Scenario) -> tuple[str, str]:
    """Plain node and edge XML for a straight road along the x axis.

    On a road with grade, every node gets its elevation as ``z`` (the profile's integral,
    :func:`wavebench.core.scenarios.elevation_at`), and an edge containing a grade breakpoint gets a
    3-D ``shape`` through it, so each stretch of one grade is one straight segment of the lane
    geometry, along which SUMO's slope is constant (``atan(rise / run)``, in degrees).
    """
    starts = (*scenario.segment_starts(), scenario.length)
    flat = scenario.grade.flat
    z = elevation_at(scenario, np.asarray(starts))
    heights = [""] * len(starts) if flat else [f' z="{_fmt(h)}"' for h in z]
    nodes = [f'  <node id="n{i}" x="{_fmt(x)}" y="0"{heights[i]}/>' for i, x in enumerate(starts)]
    breaks = scenario.grade.starts()
    edges = []
    for i, s in enumerate(scenario.segments):
        inner = breaks[(breaks > starts[i]) & (breaks < starts[i + 1])]
        shape = ""
        if inner.size:
            xs = np.concatenate(([starts[i]], inner, [starts[i + 1]]))
            shape = ' shape="' + " ".join(f"{_fmt(x)},0,{_fmt(h)}" for x, h in
                                          zip(xs, elevation_at(scenario, xs), strict=True)) + '"'
        edges.append(f'  <edge id={quoteattr(s.id)} from="n{i}" to="n{i + 1}" numLanes="{scenario.lanes}" '
                     f'speed="{s.speed_limit}" length="{_fmt(s.length)}"{shape}/>')
    return "<nodes>\n" + "\n".join(nodes) + "\n</nodes>\n", "<edges>\n" + "\n".join(edges) + "\n</edges>\n"


def ring_edge_ids(scenario: Scenario) -> tuple[str, ...]:
    """SUMO edge ids of a ring: the segment id with the edge's number (``ring_0`` ...)."""
    return tuple(f"{scenario.segments[0].id}_{k}" for k in range(RING_EDGES))


def _ring_xml(scenario: Scenario) -> tuple[str, str]:
    """Plain node and edge XML for a counter-clockwise circle of the scenario's circumference."""
    seg = scenario.segments[0]
    radius = seg.length / (2.0 * math.pi)

    def xy(frac: float) -> tuple[str, str]:
        angle = 2.0 * math.pi * frac
        return _fmt(radius * math.cos(angle)), _fmt(radius * math.sin(angle))

    def point(frac: float) -> str:
        return ",".join(xy(frac))

    nodes = []
    for k in range(RING_EDGES):
        x, y = xy(k / RING_EDGES)
        nodes.append(f'  <node id="r{k}" x="{x}" y="{y}"/>')
    edges = []
    for k, edge_id in enumerate(ring_edge_ids(scenario)):
        shape = " ".join(point((k + j / _ARC_POINTS) / RING_EDGES) for j in range(_ARC_POINTS + 1))
        edges.append(
            f'  <edge id={quoteattr(edge_id)} from="r{k}" to="r{(k + 1) % RING_EDGES}" '
            f'numLanes="{scenario.lanes}" speed="{seg.speed_limit}" spreadType="center" '
            f'length="{_fmt(seg.length / RING_EDGES)}" shape="{shape}"/>'
        )
    return "<nodes>\n" + "\n".join(nodes) + "\n</nodes>\n", "<edges>\n" + "\n".join(edges) + "\n</edges>\n"


def netconvert_binary() -> str:
    """Path of the netconvert shipped with the ``eclipse-sumo`` wheel (no ``SUMO_HOME`` needed)."""
    import sumo  # the eclipse-sumo wheel; imported here so the module loads without it

    return str(Path(sumo.SUMO_HOME) / "bin" / "netconvert")


def read_lanes(net_path: Path) -> tuple[dict[str, float], dict[int, float]]:
    """[m] lane lengths by lane id and lateral centre offsets by lane index, as netconvert wrote them.

    Internal (junction) lanes are included in the lengths when present, so a check over them
    catches a net built with internal links.
    """
    import sumolib  # optional dependency, part of wavebench[sumo]

    net = sumolib.net.readNet(str(net_path), withInternal=True)
    lengths: dict[str, float] = {}
    lane_y: dict[int, float] = {}
    for edge in net.getEdges(withInternal=True):
        for lane in edge.getLanes():
            lengths[lane.getID()] = lane.getLength()
            if not edge.getID().startswith(":"):
                lane_y.setdefault(lane.getIndex(), lane.getShape()[0][1])
    return lengths, lane_y


def build_network(scenario: Scenario, workdir: Path) -> Network:
    """Write plain XML for ``scenario``, run netconvert, and check the lanes it built.

    Args:
        scenario: the scenario whose segments, lanes and speed limits define the road.
        workdir: directory for the plain XML and the ``.net.xml`` (created if missing).

    Returns:
        The built network with the position mapping the backend needs.

    Raises:
        NetworkError: netconvert failed, or the lanes do not add up to the scenario's length
            within :data:`LENGTH_TOLERANCE_M`.
    """
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    ring = scenario.kind == "ring"
    nod, edg = _ring_xml(scenario) if ring else _road_xml(scenario)
    nod_path, edg_path = workdir / "net.nod.xml", workdir / "net.edg.xml"
    net_path = workdir / "net.net.xml"
    nod_path.write_text(nod)
    edg_path.write_text(edg)
    cmd = [netconvert_binary(), "--node-files", str(nod_path), "--edge-files", str(edg_path),
           "--output-file", str(net_path), "--no-internal-links", "true", "--no-turnarounds", "true",
           "--offset.disable-normalization", "true", "--no-warnings", "true"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=60, check=False)
    if done.returncode != 0:
        raise NetworkError(f"netconvert failed for {scenario.id!r}: {done.stderr.strip()[-500:]}")

    if ring:
        edges = ring_edge_ids(scenario)
        step = scenario.segments[0].length / RING_EDGES
        offsets = {e: k * step for k, e in enumerate(edges)}
        limits = dict.fromkeys(edges, scenario.segments[0].speed_limit)
    else:
        edges = tuple(s.id for s in scenario.segments)
        offsets = dict(zip(edges, scenario.segment_starts(), strict=True))
        limits = {s.id: s.speed_limit for s in scenario.segments}

    lengths, lane_y = read_lanes(net_path)
    network = Network(
        path=net_path, kind=scenario.kind, edges=edges, offsets=offsets, speed_limits=limits,
        lane_lengths=lengths,
        lane_y=tuple(0.0 if ring else lane_y[i] for i in range(scenario.lanes)),
        length=scenario.length, lanes=scenario.lanes,
    )
    internal = [lane for lane in lengths if lane.startswith(":")]
    if internal or abs(network.lane_length_total - scenario.length) > LENGTH_TOLERANCE_M:
        raise NetworkError(
            f"netconvert built {network.lane_length_total:.2f} m of lane (internal lanes: {len(internal)}) "
            f"for {scenario.id!r}, whose length is {scenario.length:.2f} m"
        )
    return network
