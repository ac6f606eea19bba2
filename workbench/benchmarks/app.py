"""``workbench bench app``: click-to-mesh-update latency and vertex updates per second reaching a client.

A raw websocket client (:mod:`workbench.app.wsprobe`) stands in for the browser: it receives exactly the
frames a browser would, decodes the mesh's vertex arrays and sends click rays as the viser client does.

1. Live rate: the registration runs in its loop thread on a generated subject (2502 vertices by default);
   the figure is mesh updates received per second, with the engine's iterations per second beside it
   (an update can only follow an iteration).
2. Delivery capacity: a producer thread offers new 2502-vertex frames at 200 Hz, faster than any engine;
   the figure is the updates per second that reach the client (the view caps them at 60).
3. Latency: N clicks on the axial slice while the registration runs; for each, the time from sending the
   click to receiving (a) the first update of the board (the gesture's preview: its mark and the
   provisional contour, drawn before the engine has the gesture) and (b) the first vertex array computed
   after the spring took effect (matched by content). No browser draws here, so this is the server's and
   the network's share of the click-to-first-update latency; the browser's drawing comes on top (the
   expert session measures both, see ``workbench.app.expert_session``).
Prints medians; the machine is shared, so figures are noisy. ``--json PATH`` also writes them.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from workbench.app.state import Frame, WorkbenchState
from workbench.app.wsprobe import RawClient, vertex_digest


def _say(*parts: object) -> None:
    print(*parts)  # noqa: T201


def _frame(state: WorkbenchState) -> Frame:
    assert state.frame is not None
    return state.frame


def _rate(client: RawClient, seconds: float) -> float:
    n0, t0 = len(client.arrivals), time.monotonic()
    time.sleep(seconds)
    return (len(client.arrivals) - n0) / (time.monotonic() - t0)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="workbench bench app", description=__doc__.splitlines()[0] if __doc__ else None
    )
    p.add_argument("--clicks", type=int, default=20)
    p.add_argument("--vertices", type=int, default=2502)
    p.add_argument("--seconds", type=float, default=5.0, help="duration of each rate measurement")
    p.add_argument("--spacing", type=float, default=2.0, help="voxel size of the generated subjects, mm")
    p.add_argument("--mode", choices=("init", "deform"), default="deform")
    p.add_argument("--json", default=None, help="also write the figures to this JSON file")
    args = p.parse_args(argv)

    from workbench.app.demo import load_into, prepare_subjects
    from workbench.app.view import WorkbenchApp

    work = Path(tempfile.mkdtemp(prefix="workbench-bench-app-"))
    files = prepare_subjects(work, spacing=args.spacing)
    state = WorkbenchState()
    app = WorkbenchApp(state, port=0, work_dir=work)
    # digest of every vertex array the view pushed -> (push time, iteration)
    pushed: dict[str, tuple[float, int]] = {}
    push = app._push_mesh

    def recording_push(frame):  # type: ignore[no-untyped-def]
        push(frame)
        # the 3D pane draws the surface in its own frame: the digest of what is sent
        pushed[vertex_digest(app.panes._local3d(frame.vertices))] = (time.monotonic(), frame.iteration)

    app._publisher._push = recording_push
    client: RawClient | None = None
    try:
        load_into(state, files, n_vertices=args.vertices)
        n = _frame(state).vertices.shape[0]
        if args.mode == "deform":
            state.command("set_mode", mode="deform", clusters=300)
        client = RawClient(f"ws://127.0.0.1:{app.port}")
        time.sleep(1.0)
        assert state.target is not None
        _say(f"subject {state.target.shape} voxels of {args.spacing} mm, mesh {n} vertices, mode {args.mode}")

        # 1. live rate while the registration runs
        state.start()
        time.sleep(1.0)
        it0, t0 = _frame(state).iteration, time.monotonic()
        live = _rate(client, args.seconds)
        engine = (_frame(state).iteration - it0) / (time.monotonic() - t0)
        _say(f"live: {live:.1f} mesh updates/s reached the client; engine {engine:.1f} iterations/s")

        # 3. click latency while it runs
        vol = state.target
        z = float(app.panes.cursor[2])
        rng = np.random.default_rng(0)
        lat_client, lat_server, lat_first, lat_preview = [], [], [], []
        lo, hi = vol.bounds()
        c = 0.5 * (lo + hi)
        for _ in range(args.clicks):
            xy = c[:2] + rng.uniform(-20, 20, 2)
            origin, direction = app.board_ray("axial", np.array([xy[0], xy[1], z]))  # on the axial pane
            t_send = client.click(origin, direction)
            end = time.monotonic() + 10.0
            while time.monotonic() < end and not (app.clicks and app.clicks[-1].time >= t_send):
                time.sleep(0.0005)
            ev = app.clicks[-1]
            assert ev.future is not None, ev.error
            ev.future.result(10.0)
            effect = _frame(state).iteration  # frame published right after the command
            # first pushed array computed after the spring took effect, and when the client got it
            got = None
            while time.monotonic() < end and got is None:
                for a in list(client.arrivals):
                    info = pushed.get(a.digest)
                    if a.time >= t_send and info is not None and info[1] > effect:
                        got = (a.time, info[0])
                        break
                time.sleep(0.0005)
            if got is None:
                _say("a click got no mesh update within 10 s")
                continue
            first = next(a.time for a in client.arrivals if a.time >= t_send)
            lat_first.append(first - t_send)
            marks = next((t for t, name in list(client.node_updates)
                          if t >= t_send and name == "/board/axial/marks"), None)
            if marks is not None:
                lat_preview.append(marks - t_send)
            lat_client.append(got[0] - t_send)
            lat_server.append(got[1] - ev.time)
            state.undo().result(10.0)  # keep the mesh from collecting springs
            time.sleep(0.05)
        state.pause()
        if lat_client:
            _say(
                f"click -> first mesh update after the spring, received by the client: median "
                f"{1e3 * statistics.median(lat_client):.1f} ms (max {1e3 * max(lat_client):.1f} ms) over "
                f"{len(lat_client)} clicks; server click -> push median {1e3 * statistics.median(lat_server):.1f} ms"
            )
            _say(
                f"click -> first mesh update of any kind: median {1e3 * statistics.median(lat_first):.1f} ms"
            )
        if lat_preview:
            _say(
                f"click -> the gesture's preview (its mark on the axial pane) received by the client: median "
                f"{1e3 * statistics.median(lat_preview):.1f} ms (max {1e3 * max(lat_preview):.1f} ms) over "
                f"{len(lat_preview)} clicks"
            )

        # 2. delivery capacity: frames offered at 200 Hz by a producer thread
        base = _frame(state)
        stop = threading.Event()

        def produce() -> None:
            k = 0
            while not stop.is_set():
                k += 1
                v = base.vertices + 0.01 * np.sin(k)
                app._offer(
                    type(base)(v, base.iteration + k, base.mode, base.springs, base.drag, False, False)
                )
                time.sleep(0.005)

        th = threading.Thread(target=produce, daemon=True)
        th.start()
        time.sleep(0.5)
        cap = _rate(client, args.seconds)
        stop.set()
        th.join()
        mb = client.bytes / 1e6
        _say(
            f"capacity: {cap:.1f} updates/s of {n} vertices reached the client (cap 60); {mb:.1f} MB received"
        )
        preview_ms = 1e3 * statistics.median(lat_preview) if lat_preview else float("nan")
        engine_ms = 1e3 * statistics.median(lat_client) if lat_client else float("nan")
        _say(
            f"targets: click -> first update (the preview) <= 100 ms: {'met' if preview_ms <= 100 else 'NOT met'} "
            f"({preview_ms:.1f} ms); the engine's surface within 1 s: {'met' if engine_ms <= 1000 else 'NOT met'} "
            f"({engine_ms:.1f} ms); >= 30 updates/s: live {'met' if live >= 30 else 'NOT met'}, capacity "
            f"{'met' if cap >= 30 else 'NOT met'}"
        )
        if args.json:
            import json

            Path(args.json).parent.mkdir(parents=True, exist_ok=True)
            Path(args.json).write_text(json.dumps({
                "command": "workbench bench app " + " ".join(argv if argv is not None else []),
                "vertices": n, "mode": args.mode, "clicks": args.clicks,
                "click_to_preview_received_ms": {"median": preview_ms, "all": [1e3 * x for x in lat_preview]},
                "click_to_engine_surface_received_ms": {"median": engine_ms, "all": [1e3 * x for x in lat_client]},
                "server_click_to_engine_push_ms": {"median": 1e3 * statistics.median(lat_server) if lat_server
                                                   else float("nan")},
                "live_updates_per_s": live, "engine_iterations_per_s": engine, "capacity_updates_per_s": cap,
            }, indent=1) + "\n")
    finally:
        if client is not None:
            client.close()
        app.stop()
    return 0
