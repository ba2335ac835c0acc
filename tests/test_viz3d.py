"""The 3-D attitude scene (workbench.viz.scene) on a real viser server, server side.

A real ``viser.ViserServer`` runs on a free 127.0.0.1 port; the scene is built
from a quick real fit of the sample case (population 20, 5 generations: the
attitude need not be right, only drawn as computed). Node names are read from
viser's own node registry; orientations are checked against the A(q) of
``docs/design.md``, section 2, through viser's and scipy's quaternion -> matrix
conversions; colours against Bokeh's Viridis256 palette and the ordering of the currents.
"""

import re
import time
from pathlib import Path

import numpy as np
import panel as pn
import pytest
import viser  # noqa: E402
from helpers import active_tab, free_port
from scipy.spatial.transform import Rotation, Slerp
from viser.transforms import SO3  # noqa: E402

from workbench.app import ReconApp  # noqa: E402
from workbench.core.constants import R_EARTH_MEAN  # noqa: E402
from workbench.core.frames import attitude_matrix, quaternion_from_euler  # noqa: E402
from workbench.io.case import load_case  # noqa: E402
from workbench.methods import reconstruct  # noqa: E402
from workbench.viz import scene as viz3d  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "data" / "aist-like" / "case.toml"


def _luminance(rgb):
    # Rec. 709 relative luminance weights (ITU-R BT.709)
    rgb = np.asarray(rgb, float)
    return rgb @ np.array([0.2126, 0.7152, 0.0722])


@pytest.fixture(scope="module")
def server():
    s = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    yield s
    s.stop()


@pytest.fixture(scope="module")
def result():
    case = load_case(SAMPLE)
    de = case.de
    de.population, de.max_generations, de.min_generations = 20, 5, 0
    de.restarts, de.polish, de.start = 1, False, "de"
    return reconstruct(case)


@pytest.fixture()
def scene(server, result, request):
    sc = viz3d.AttitudeScene(server.scene, result, root=f"/t_{request.node.name[:20]}")
    yield sc
    sc.remove()


def test_named_nodes_are_in_viser_node_registry(server, result):
    # truth: viser's own registry of the scene tree (what clients receive)
    sc = viz3d.AttitudeScene(server.scene, result)
    try:
        k = len(result.case.panels)
        expected = {"/spacecraft", "/spacecraft/bus", "/spacecraft/axes", "/orbital_axes", "/sun",
                    "/nadir", "/earth", "/trail"} | {f"/spacecraft/panel_{i}" for i in range(k)}
        registry = set(server.scene._handle_from_node_name)
        assert expected <= registry
        assert set(sc.node_names) == expected
        # a prefixed scene keeps its own names, next to the first one
        other = viz3d.AttitudeScene(server.scene, result, root="/session_b")
        assert {"/session_b" + n for n in expected} | {"/session_b"} <= set(server.scene._handle_from_node_name)
        other.remove()
        assert not any(n.startswith("/session_b") for n in server.scene._handle_from_node_name)
    finally:
        sc.remove()


def test_set_time_puts_attitude_on_body_node_rows_of_A_abs_1e_6(scene, result):
    # truth: the A(q) of docs/design.md, section 2 (body axes in O are its rows)
    # and the rotation that viser (viser.transforms.SO3, three.js's convention) and scipy apply to wxyz
    n = len(result.t)
    for i in (0, n // 3, n - 1):
        scene.set_time(result.t[i])
        wxyz = np.asarray(scene.handles["spacecraft"].wxyz, float)
        q = result.q[i] / np.linalg.norm(result.q[i])
        assert abs(abs(np.dot(wxyz, q)) - 1.0) < 1e-9     # q and -q are one attitude
        A = attitude_matrix(q)
        R_viser = SO3(wxyz=wxyz).as_matrix()
        R_scipy = Rotation.from_quat(wxyz, scalar_first=True).as_matrix()
        for axis in range(3):
            e = np.eye(3)[axis]
            np.testing.assert_allclose(R_viser @ e, A[axis], atol=1e-6)
            np.testing.assert_allclose(R_scipy @ e, A[axis], atol=1e-6)


def test_trail_follows_the_body_axis_tips_over_the_last_window_1e_6(scene, result):
    # truth: the rotation viser applies to the spacecraft node (SO3 of its
    # wxyz, three.js convention) carries the body-axis tips; the trail's
    # newest points are those tips at the cursor, its oldest TRAIL_S earlier
    n = len(result.t)
    t = result.t[n // 2]
    scene.set_time(t)
    R = SO3(wxyz=np.asarray(scene.handles["spacecraft"].wxyz, float)).as_matrix()
    pts = scene.trail_points                     # (segments, 2, 3)
    newest = pts[-3:, 1]                         # one segment per axis, in axis order
    np.testing.assert_allclose(newest, 1.2 * viz3d.BUS_SIZE * R.T, atol=1e-6)
    steps = int(round(viz3d.TRAIL_S / (result.t[1] - result.t[0])))
    assert len(pts) == 3 * steps
    # every point is a tip: at the axis length from the centre
    np.testing.assert_allclose(np.linalg.norm(pts, axis=2), 1.2 * viz3d.BUS_SIZE, atol=1e-6)
    assert scene.name("trail") in scene.node_names


def test_mid_step_attitude_matches_scipy_slerp_within_0_01_deg(scene, result):
    # truth: scipy's Slerp between the neighbouring grid attitudes
    i = len(result.t) // 2
    t_mid = 0.5 * (result.t[i] + result.t[i + 1])
    scene.set_time(t_mid)
    wxyz = np.asarray(scene.handles["spacecraft"].wxyz, float)
    rots = Rotation.from_quat(result.q[i:i + 2], scalar_first=True)
    ref = Slerp(result.t[i:i + 2], rots)([t_mid])[0]
    got = Rotation.from_quat(wxyz, scalar_first=True)
    assert np.degrees((got.inv() * ref).magnitude()) < 0.01


def test_panel_colours_follow_currents_brightest_is_largest(scene, result):
    # truth: the ordering of the currents themselves; viridis lightness rises
    # monotonically, so plate luminance must order like the currents
    k = len(result.case.panels)
    for source, series in (("model", result.model_grid), ("measured", result.problem.y)):
        scene.set_source(source)
        spread = np.fmax.reduce(series, axis=1) - np.fmin.reduce(series, axis=1)  # NaN rows, no warning
        i = int(np.nanargmax(np.where(np.isfinite(spread), spread, -1)))
        scene.set_time(result.t[i])
        cur = series[i]
        lum = np.array([_luminance(scene.handles[f"panel_{j}"].color) for j in range(k)])
        ok = np.isfinite(cur)
        assert np.argmax(np.where(ok, lum, -1)) == np.nanargmax(cur)
        order = np.argsort(cur[ok])
        assert np.all(np.diff(lum[ok][order]) >= 0)


def test_missing_measurement_is_grey():
    rgb = viz3d.map_colors([np.nan, 0.5], 0.0, 1.0)
    assert tuple(rgb[0]) == viz3d.NO_DATA_RGB and tuple(rgb[1]) != viz3d.NO_DATA_RGB


def test_colormap_matches_bokeh_viridis256_within_6_of_255():
    # truth: Bokeh's Viridis256 palette (matplotlib's viridis table)
    from bokeh.palettes import Viridis256
    ref = np.array([[int(c[i:i + 2], 16) for i in (1, 3, 5)] for c in Viridis256], float)
    s = np.linspace(0.0, 1.0, 256)
    got = viz3d.map_colors(s, 0.0, 1.0).astype(float)
    assert np.max(np.abs(got - ref)) <= 6


def test_earth_toward_nadir_with_apparent_radius_asin_R_over_r_1e_9(scene, result):
    # truth: the angular radius of a sphere seen from outside, asin(R / d),
    # with R the mean Earth radius and d = |r_eci| of the arc
    i = len(result.t) // 4
    scene.set_time(result.t[i])
    e = scene.handles["earth"]
    pos = np.asarray(e.position, float)
    d = np.linalg.norm(pos)
    np.testing.assert_allclose(pos / d, [-1.0, 0.0, 0.0], atol=1e-12)
    r = np.linalg.norm(result.problem.arc.r_eci[i])
    assert abs(np.arcsin(e.radius / d) - np.arcsin(R_EARTH_MEAN / r)) < 1e-9
    assert d - e.radius > 1.0          # the Earth does not swallow the spacecraft


def test_sun_arrow_points_along_sun_O_1e_6(scene, result):
    # truth: the arc's Sun direction in O (workbench.core.arc, checked against skyfield there)
    i = len(result.t) // 2
    scene.set_time(result.t[i])
    pts = np.asarray(scene.handles["sun"].points, float)[0]
    v = pts[1] - pts[0]
    np.testing.assert_allclose(v / np.linalg.norm(v), result.problem.arc.sun_O[i], atol=1e-6)


def test_set_attitude_history_redraws_the_new_attitude(scene, result):
    # a live update (current best of a fit): an independent attitude, a fixed rotation
    q_new = np.tile(quaternion_from_euler(0.3, -0.2, 1.1), (len(result.t), 1))
    scene.set_time(result.t[5])
    scene.set_attitude_history(result.t, q_new, np.zeros_like(result.model_grid))
    wxyz = np.asarray(scene.handles["spacecraft"].wxyz, float)
    np.testing.assert_allclose(SO3(wxyz=wxyz).as_matrix()[:, 0], attitude_matrix(q_new[0])[0], atol=1e-6)
    with pytest.raises(ValueError):
        scene.set_attitude_history(result.t[:3], q_new[:3])


def test_view_helper_slider_moves_the_attitude(result):
    # truth: the Result's own attitude at the slider's time (the notebook path)
    srv = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        sc, url = viz3d.view(result, server=srv)
        assert url == f"http://127.0.0.1:{srv.get_port()}/"
        assert "/spacecraft" in srv.scene._handle_from_node_name
        slider, _choice = sc.gui
        slider.value = float(result.t[-1])        # as if dragged in the viser panel
        assert _wait(lambda: sc.t_s == float(result.t[-1]))
        wxyz = np.asarray(sc.handles["spacecraft"].wxyz, float)
        assert abs(abs(np.dot(wxyz, result.q[-1] / np.linalg.norm(result.q[-1]))) - 1.0) < 1e-9
    finally:
        srv.stop()


def test_export_html_is_self_contained_and_records_every_frame(result, tmp_path):
    # truth: viser's own offline format (base64 scene in __VISER_EMBED_DATA__);
    # more frames must record more scene updates
    import base64
    short = viz3d.export_html(result, tmp_path / "a.html", n_frames=2)
    long_ = viz3d.export_html(result, n_frames=40)
    assert (tmp_path / "a.html").read_text(encoding="utf-8") == short
    sizes = []
    for doc in (short, long_):
        m = re.search(r'window.__VISER_EMBED_DATA__="([A-Za-z0-9+/=]+)"', doc)
        assert m and doc.lstrip().lower().startswith("<!doctype html")
        sizes.append(len(base64.b64decode(m.group(1))))
    assert sizes[1] > sizes[0] > 0


def test_get_server_is_one_server_on_127_0_0_1_from_env_port(monkeypatch):
    port = free_port()
    monkeypatch.setenv("WORKBENCH_VISER_PORT", str(port))
    monkeypatch.delenv("WORKBENCH_VISER_HOST", raising=False)
    monkeypatch.setattr(viz3d, "_server", None)
    s = viz3d.get_server()
    try:
        assert viz3d.get_server() is s
        assert s.get_host() == "127.0.0.1" and s.get_port() == port
        assert viz3d.server_url(s, "localhost") == f"http://localhost:{port}/"
    finally:
        s.stop()


def _connect(view):
    # a raw viser websocket client, as the browser's iframe would connect;
    # viser counts a client as connected after its first camera message
    from urllib.parse import parse_qs, urlsplit

    import msgspec
    from viser import _messages
    from websockets.sync.client import connect
    ws_url = parse_qs(urlsplit(view.url("127.0.0.1")).query)["websocket"][0]
    ws = connect(ws_url, subprotocols=[f"viser-v{viser.__version__}"], open_timeout=10)
    cam = _messages.ViewerCameraMessage(
        wxyz=(1.0, 0.0, 0.0, 0.0), position=(3.0, 3.0, 3.0), fov=1.0, near=0.01, far=100.0,
        image_height=600, image_width=800, look_at=(0.0, 0.0, 0.0), up_direction=(0.0, 0.0, 1.0))
    ws.send(msgspec.msgpack.encode(cam.as_serializable_dict()))
    return ws


def _wait(cond, timeout=10.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.05)
    return False


def test_two_sessions_draw_into_their_own_client_scenes(server, result):
    # truth: viser's per-client node registries (client.scene) and the token
    # each websocket connected with; session A's time must not move B's spacecraft
    a = viz3d.SessionView(server)
    b = viz3d.SessionView(server)
    a.set_data(result)
    b.set_data(result)
    ca, cb = _connect(a), _connect(b)
    try:
        assert _wait(lambda: len(a.scenes) == 1 and len(b.scenes) == 1)
        (sa,), (sb,) = a.scenes.values(), b.scenes.values()
        assert sa.scene is not sb.scene and sa.scene is not server.scene
        assert "/spacecraft" in sa.scene._handle_from_node_name
        assert "/spacecraft" in sb.scene._handle_from_node_name
        assert "/spacecraft" not in server.scene._handle_from_node_name   # nothing broadcast
        n = len(result.t)
        a.set_time(result.t[n - 1])
        b.set_time(result.t[0])
        qa = np.asarray(sa.handles["spacecraft"].wxyz)
        qb = np.asarray(sb.handles["spacecraft"].wxyz)
        assert abs(abs(np.dot(qa, result.q[n - 1] / np.linalg.norm(result.q[n - 1]))) - 1) < 1e-9
        assert abs(abs(np.dot(qb, result.q[0] / np.linalg.norm(result.q[0]))) - 1) < 1e-9
        assert a.url("127.0.0.1").startswith("http://127.0.0.1:") and a.token != b.token
    finally:
        ca.close()
        cb.close()
        assert _wait(lambda: not a.scenes and not b.scenes)
        a.close()
        b.close()


def test_viser_contract_live_connection_request_path(server):
    # the one private access to viser (scene.websocket_request_path, pinned in
    # pyproject.toml): each client's websocket request path, which carries the
    # session token of the URL it connected by
    view = viz3d.SessionView(server)
    ws = _connect(view)
    try:
        def ours():
            return [c for c in server.get_clients().values()
                    if f"{viz3d.TOKEN_PARAM}={view.token}" in (viz3d.websocket_request_path(server, c) or "")]
        assert _wait(lambda: len(ours()) == 1)
        (client,) = ours()
        assert viz3d.client_token(server, client) == view.token
        assert _wait(lambda: client.client_id in view.scenes)
    finally:
        ws.close()
        _wait(lambda: not view.scenes)
        view.close()


def test_app_wiring_live_best_result_and_time_player(server):
    # truth: the Result the app's own fit returns (its q at each grid time) and
    # the plots' time axis in minutes; the app is not served, so its scene is
    # given a SessionView on the test server and a raw websocket client
    app = ReconApp()
    for w, v in ((app.w_population, 20), (app.w_max_gen, 5), (app.w_min_gen, 0), (app.w_restarts, 1),
                 (app.w_polish, False), (app.w_strategy, "published"), (app.w_start, "de")):
        w.value = v
    app.view3d.view = view = viz3d.SessionView(server)
    live = []
    orig = app._live_view3d
    app._live_view3d = lambda best: (orig(best), live.append(best))   # counts successes only
    ws = _connect(view)
    try:
        assert _wait(lambda: len(view.scenes) == 1)
        app.w_run.clicks += 1
        assert app.session.wait(120) and app.session.status == "done", app.session.error
        assert _wait(lambda: app.session.result is not None and app.view3d.times is not None)
        r = app.session.result
        assert live, "no live update of the 3-D view during the fit"
        (sc,) = view.scenes.values()
        assert sc is not None and "/spacecraft" in sc.scene._handle_from_node_name
        for k in (0, len(r.t) // 2, len(r.t) - 1):
            app.w_time.value = k
            wxyz = np.asarray(sc.handles["spacecraft"].wxyz, float)
            assert abs(abs(np.dot(wxyz, r.q[k] / np.linalg.norm(r.q[k]))) - 1.0) < 1e-9
            assert app.view3d.spans and all(abs(sp.location - r.t[k] / 60.0) < 1e-12 for sp in app.view3d.spans)
        # clicking a Result plot (a Bokeh Tap event at x minutes) moves the time to the nearest grid point
        from bokeh.events import Tap
        figs = [o.object for o in app.result_pane.select(pn.pane.Bokeh)
                if "tap" in getattr(o.object, "_event_callbacks", {})]
        assert figs
        k = len(r.t) // 3
        figs[-1]._trigger_event(Tap(figs[-1], x=r.t[k] / 60.0 + 1e-4, y=0.0))
        assert app.w_time.value == k
        wxyz = np.asarray(sc.handles["spacecraft"].wxyz, float)
        assert abs(abs(np.dot(wxyz, r.q[k] / np.linalg.norm(r.q[k]))) - 1.0) < 1e-9
        app.w_source3d.value = "measured"
        assert sc.source == "measured"
    finally:
        ws.close()
        _wait(lambda: not view.scenes)
        view.close()


# -- what the scene explains: legend, camera presets, viser's panel, clearing ---------------


def _received(ws, want, timeout=30.0):
    """The messages (dicts with ``"type"``) a raw viser client received, read
    until ``want(messages)`` holds or ``timeout`` s pass.

    Decoded as viser's client does (``viser.infra``'s wire format: two 8-byte
    lengths, zstd-compressed msgpack, then raw buffers)."""
    import msgspec
    import zstandard
    got = []
    end = time.monotonic() + timeout
    while not want(got) and time.monotonic() < end:
        try:
            raw = ws.recv(timeout=0.5)
        except TimeoutError:
            continue
        n_inner = int.from_bytes(raw[0:8], "little")
        n_comp = int.from_bytes(raw[8:16], "little")
        inner = zstandard.ZstdDecompressor().decompress(raw[16:16 + n_comp], max_output_size=n_inner)
        got += msgspec.msgpack.decode(inner)["messages"]
    return got


def _rows(colors):
    """The distinct RGB rows of a colour prop (one colour or one per item), in order."""
    out = []
    for c in np.asarray(colors).reshape(-1, 3):
        if tuple(int(v) for v in c) not in out:
            out.append(tuple(int(v) for v in c))
    return tuple(out)


def _of_type(messages, name):
    return [m for m in messages if m["type"] == name]


@pytest.fixture(scope="module")
def gnss_data():
    """Scene data of the GNSS demo case drawn at its true attitude (method G)."""
    import json

    from workbench.methods import build_gnss_problem
    demo = ROOT / "data" / "gnss-demo" / "case.toml"
    pr = build_gnss_problem(load_case(demo))
    q = np.array(json.loads((demo.parent / "truth.json").read_text())["history"]["q"])
    return viz3d.scene_data_from_problem(pr, q, None)


def test_legend_names_what_each_method_draws_in_the_colours_viser_was_sent(server, result, gnss_data):
    # truth: the colours in the props viser sends for each node (the handles'),
    # and which nodes the scene of each method has
    for data, root in ((viz3d.SceneData.from_result(result), "/leg_s"), (gnss_data, "/leg_g")):
        sc = viz3d.AttitudeScene(server.scene, data, root=root)
        try:
            if data.los_t is not None:
                # an epoch with tracked, untracked and hidden satellites in view
                k = int(np.argmax([(t & u).any() + (~t & u).any() + (~u).any() for t, u in
                                   zip(data.los_tracked, data.los_usable, strict=True)]))
                sc.set_time(data.los_t[k])
            legend = {e.key: e for e in viz3d.legend_entries(data, "model")}
            h = sc.handles
            assert legend["nadir"].colors == _rows(h["nadir"].colors)
            assert legend["earth"].colors == (tuple(h["earth"].color),)
            assert legend["bus"].colors == (tuple(h["bus"].color),)
            assert legend["body_axes"].colors == _rows(h["body_axes"].colors)
            assert legend["orbital_axes"].colors == _rows(h["orbital_axes"].colors)
            (sun_rgb,) = _rows(h["sun"].colors)
            assert sun_rgb in legend.get("sun", legend.get("sun_eclipse")).colors
            if data is gnss_data:
                # no panel currents: grey panels, no colour scale; the antenna and lines of sight
                assert "panels" not in legend and legend["panels_no_data"].colors == (viz3d.NO_DATA_RGB,)
                assert all(tuple(h[f"panel_{i}"].color) == viz3d.NO_DATA_RGB for i in range(len(data.panels)))
                assert legend["antenna"].colors == _rows(h["antenna"].colors)
                assert legend["antenna_cone"].colors == (tuple(h["antenna_cone"].color),)
                drawn = set(_rows(h["gnss_los"].colors))
                assert drawn == {legend["los_tracked"].colors[0], legend["los_untracked"].colors[0]}
                assert _rows(h["gnss_los_hidden"].colors) == legend["los_hidden"].colors
            else:
                assert not {"antenna", "antenna_cone", "los_tracked", "los_untracked", "los_hidden"} & set(legend)
                assert "antenna" not in h and "gnss_los" not in h
                # the scale's ends are the colours of no current and of imax on the plates' colormap
                imax = float(np.max(data.imax_a))
                scale = legend["panels"]
                assert scale.scale and "model current" in scale.label and scale.high == f"{imax:.2f} A"
                assert scale.colors[0] == tuple(int(c) for c in viz3d.map_colors([0.0], 0, imax)[0])
                assert scale.colors[-1] == tuple(int(c) for c in viz3d.map_colors([imax], 0, imax)[0])
                plates = {tuple(h[f"panel_{i}"].color) for i in range(len(data.panels))}
                lo, hi = _luminance(scale.colors[0]), _luminance(scale.colors[-1])
                assert all(lo - 1 <= _luminance(c) <= hi + 1 for c in plates if c != viz3d.NO_DATA_RGB)
                assert "measured current" in {e.key: e for e in viz3d.legend_entries(data, "measured")}[
                    "panels"].label
        finally:
            sc.remove()


def test_tumbler_scene_is_the_sun_frame_sun_on_y_no_nadir_no_earth(server, tumbler_result):
    # truth: docs/design.md section 7 (the Sun fixed on +Y_I; q the body relative to I)
    # and the colours and nodes viser was sent
    from workbench.core.frames import attitude_matrix
    data = viz3d.SceneData.from_result(tumbler_result)
    assert data.frame == "inertial-sun" and data.sun_frame
    np.testing.assert_array_equal(data.sun_O, np.tile([0.0, 1.0, 0.0], (len(data.t), 1)))
    np.testing.assert_array_equal(data.q, tumbler_result.q)
    sc = viz3d.AttitudeScene(server.scene, data, root="/tumbler")
    try:
        h = sc.handles
        assert "nadir" not in h and "earth" not in h and "orbital_axes" not in h
        # the Sun arrow along +Y of the world (Sun) frame
        pts = np.asarray(h["sun"].points).reshape(-1, 2, 3)[0]
        np.testing.assert_allclose((pts[1] - pts[0]) / np.linalg.norm(pts[1] - pts[0]), [0, 1, 0], atol=1e-6)
        # the body node is the fitted attitude: the Sun in body axes is A(q) Y_I
        sc.set_time(data.t[3])
        A = attitude_matrix(np.asarray(h["spacecraft"].wxyz, float))
        np.testing.assert_allclose(A @ [0.0, 1.0, 0.0], attitude_matrix(data.q[3])[:, 1], atol=1e-6)
        legend = {e.key: e for e in viz3d.legend_entries(data, "model")}
        assert not {"nadir", "earth", "orbital_axes", "sun_eclipse"} & set(legend)
        assert legend["sun_frame_axes"].colors == _rows(h["sun_frame_axes"].colors)
        assert "not observable" in legend["sun_frame_axes"].label
        assert legend["sun"].colors == _rows(h["sun"].colors)
        assert "not observable" in viz3d.FRAME_CAPTIONS[data.frame]
        # the dead channel (no data) stays grey and the legend says what grey is
        assert tuple(h["panel_0"].color) == viz3d.NO_DATA_RGB and "panels_no_data" in legend
    finally:
        sc.remove()


def test_connected_client_gets_viser_control_panel_minimised(server):
    # truth: the messages a client receives (decoded as viser's client does);
    # viser's CONTROL_PANEL_ID names its main control panel
    from viser._gui_handles import CONTROL_PANEL_ID
    view = viz3d.SessionView(server)
    ws = _connect(view)
    try:
        msgs = _received(ws, lambda m: _of_type(m, "GuiSetPanelCollapsedMessage")
                         and _of_type(m, "ThemeConfigurationMessage"))
        collapsed = [m for m in _of_type(msgs, "GuiSetPanelCollapsedMessage") if m["uuid"] == CONTROL_PANEL_ID]
        assert collapsed and collapsed[-1]["collapsed"] is True
        theme = _of_type(msgs, "ThemeConfigurationMessage")[-1]
        assert theme["show_logo"] is False and theme["show_share_button"] is False
    finally:
        ws.close()
        _wait(lambda: not view.scenes)
        view.close()


def _angle(u, v):
    u, v = np.asarray(u, float), np.asarray(v, float)
    return float(np.arccos(np.clip(u @ v / np.linalg.norm(u) / np.linalg.norm(v), -1.0, 1.0)))


def test_camera_presets_put_the_client_camera_on_the_scene_geometry(server, result):
    # truth: the arc's Sun direction and nadir at the cursor, the drawn Earth
    # (a sphere of radius rho at distance D, seen under asin(rho / d)) and the
    # field of view the client reported (1 rad, see _connect)
    view = viz3d.SessionView(server)
    view.set_data(result)
    ws = _connect(view)
    try:
        assert _wait(lambda: len(view.scenes) == 1 and None not in view.scenes.values())
        i = len(result.t) // 3
        view.set_time(result.t[i])
        (cid,) = view.scenes
        cam = server.get_clients()[cid].camera
        view.set_camera("sun")
        sun = result.problem.arc.sun_O[i]
        np.testing.assert_allclose(cam.look_at, 0.0, atol=1e-12)
        np.testing.assert_allclose(cam.position / np.linalg.norm(cam.position), sun, atol=1e-6)
        assert abs(cam.up_direction @ sun) < 0.95        # a usable up vector
        # what the client itself was sent: the same position
        sent = _received(ws, lambda m: any(np.allclose(x["position"], cam.position)
                                           for x in _of_type(m, "SetCameraPositionMessage")))
        assert any(np.allclose(x["position"], cam.position) for x in _of_type(sent, "SetCameraPositionMessage"))
        view.set_camera("nadir")
        (sc,) = view.scenes.values()
        earth = np.asarray(sc.handles["earth"].position, float)
        # from above: the camera looks down the nadir, through the body, at the Earth
        assert _angle(cam.look_at - cam.position, earth) < 1e-6
        assert np.linalg.norm(cam.position) > 1.0 and np.allclose(cam.look_at, 0.0)
        view.set_camera("earth")
        rho, half_fov = sc.handles["earth"].radius, 0.5 * 1.0
        axis = cam.look_at - cam.position
        to_earth = earth - cam.position
        # the whole disc and the body inside the field of view
        assert _angle(axis, to_earth) + np.arcsin(rho / np.linalg.norm(to_earth)) < half_fov
        assert _angle(axis, -cam.position) < half_fov
        with pytest.raises(ValueError, match="camera preset"):
            view.set_camera("moon")
    finally:
        ws.close()
        _wait(lambda: not view.scenes)
        view.close()


def test_tab_clear_empties_the_scene_disables_the_player_and_says_why(server, result):
    # truth: the client's own node registry and the widgets' state
    from workbench.app.view3d_tab import View3DTab
    tab = View3DTab(lambda fn: fn())
    tab.view = view = viz3d.SessionView(server)
    ws = _connect(view)
    try:
        assert _wait(lambda: len(view.scenes) == 1)
        tab.set_data(result)
        (cid,) = view.scenes
        client_scene = server.get_clients()[cid].scene
        assert "/spacecraft" in client_scene._handle_from_node_name
        tab.w_time.value = 7
        tab.toggle_play()
        tab.clear("Another case is loaded.")
        assert "/spacecraft" not in client_scene._handle_from_node_name
        assert tab.time_info.object == "Another case is loaded."
        assert not tab.playing and tab.w_play.label == "▶ Play"
        controls = (tab.w_time, tab.w_play, tab.w_back, tab.w_forward, *tab.w_cameras.values())
        assert all(w.disabled for w in controls)
        assert tab.legend.object == "" and not tab.w_source3d.visible
        assert tab.times is None and tab.w_time.value == 0
        tab.step(1)                     # the player does nothing without a scene
        assert tab.w_time.value == 0
        # the next data draws again
        tab.set_data(result)
        assert "/spacecraft" in client_scene._handle_from_node_name
        assert not any(w.disabled for w in controls)
    finally:
        ws.close()
        _wait(lambda: not view.scenes)
        view.close()


def test_tab_player_is_labelled_steps_loops_and_plays_at_the_chosen_speed(result, gnss_data):
    # truth: the grid index the scene is at (w_time) after each action
    from workbench.app.view3d_tab import View3DTab
    tab = View3DTab(lambda fn: fn())
    for w in (tab.w_back, tab.w_play, tab.w_forward, tab.w_time, tab.w_speed, *tab.w_cameras.values()):
        assert w.label.strip()               # visible text on every control
    tab.set_data(result)
    n = len(result.t)
    assert tab.w_time.end == n - 1 and not tab.w_time.disabled
    tab.step(-1)
    assert tab.w_time.value == n - 1          # back from the start loops to the end
    tab.step(1)
    assert tab.w_time.value == 0
    tab.w_speed.value = 5
    tab.toggle_play()
    assert tab.playing and tab.w_play.label == "‖ Pause"
    tab._tick()                               # what the periodic callback runs
    assert tab.w_time.value == 5
    tab.toggle_play()
    assert not tab.playing and tab.w_play.label == "▶ Play"
    assert f"of {result.t[-1]:.0f} s" in tab.time_info.object
    # the panel-colour choice: shown with panel currents, hidden for method G
    assert tab.w_source3d.visible
    assert 'data-key="panels"' in tab.legend.object
    tab.set_data(gnss_data)
    assert not tab.w_source3d.visible
    assert 'data-key="los_tracked"' in tab.legend.object and 'data-key="panels"' not in tab.legend.object


BROWSER_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                "--disable-component-update", "--disable-sync", "--no-first-run", "--disable-quic"]


def _open_3d_tab(pg, url):
    pg.goto(url, timeout=120000)   # a loaded 2-core machine can take long
    pg.get_by_role("button", name="▶ Run fit").wait_for(timeout=60000)
    pg.get_by_text("3-D view", exact=True).first.click()
    frame_el = pg.locator("iframe[title='3-D attitude view']")
    frame_el.wait_for(timeout=30000)
    frame = frame_el.element_handle().content_frame()
    frame.wait_for_selector("canvas", timeout=60000)
    return frame_el, frame


def _frame_image(el, path):
    """Screenshot of an element as an (h, w, 3) int array (also saved to ``path``)."""
    from PIL import Image
    el.screenshot(path=str(path))
    return np.asarray(Image.open(path).convert("RGB"), dtype=int)


def _changed_fraction(a, b):
    """Fraction of pixels whose colour differs by more than 8 of 255 in a channel."""
    if a.shape != b.shape:
        return 1.0
    return float(np.mean(np.max(np.abs(a - b), axis=2) > 8))


def _scene_tree_text(frame):
    return frame.evaluate("() => document.body.innerText")


#: Fraction of changed pixels below which two frames of an unmoving scene
#: count as the same picture: SwiftShader's frame-to-frame noise reached
#: 0.0047 in one clean-clone run, while a body turned by 30 % of the arc
#: changed 0.034 or more of them.
SETTLED = 0.006

TIME_LINE = re.compile(r"t = (\d+) s .* of (\d+) s")


def _wait_until(pg, cond, timeout_s=60.0, what="a state"):
    """Poll ``cond()`` until it holds (the machine may be loaded: a generous deadline)."""
    end = time.monotonic() + timeout_s
    while not cond():
        assert time.monotonic() < end, f"timed out waiting for {what}"
        pg.wait_for_timeout(250)


def _time_line(pg):
    return pg.get_by_text(TIME_LINE).first.inner_text()


def _settled_frames(page, el, first, again, what):
    """Pictures of the 3-D frame ``el``, one a second after the first, until two are
    alike (their changed fraction below SETTLED): the list of them."""
    frames = [_frame_image(el, first)]

    def settled():
        page.wait_for_timeout(1000)
        frames.append(_frame_image(el, again))
        return _changed_fraction(frames[-2], frames[-1]) < SETTLED
    _wait_until(page, settled, what=what)
    return frames


@pytest.mark.browser
def test_app_3d_tab_webgl2_legend_camera_presets_player_and_separate_session_scenes(panel_server):
    # truth: the browser's own WebGL2 context on viser's canvas inside the
    # app's iframe (Debian chromium, SwiftShader); the layout boxes the browser
    # computed (legend beside the scene) and its computed styles (the active
    # panel-colour button solid); viser's own control panel (minimised, its
    # scene tree shown only once opened: what that browser was sent); pixels
    # of the iframe change when a camera preset or the time moves the view
    chromium = Path("/usr/bin/chromium")
    if not chromium.exists():
        pytest.fail("Debian's chromium is missing: scripts/test.sh installs it with apt-get")
    from playwright.sync_api import sync_playwright
    art = ROOT / "test-artifacts"
    art.mkdir(exist_ok=True)
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(chromium), args=BROWSER_ARGS)
        try:
            pa = b.new_context(viewport={"width": 1280, "height": 800}).new_page()
            pb = b.new_context(viewport={"width": 1280, "height": 800}).new_page()
            for pg in (pa, pb):
                pg.set_default_timeout(90000)
            el_a, fa = _open_3d_tab(pa, panel_server["url"])
            _, fb = _open_3d_tab(pb, panel_server["url"])
            assert "?websocket=ws%3A%2F%2F127.0.0.1%3A" in el_a.get_attribute("src")
            ok = fa.evaluate("""() => {
                const c = document.querySelector('canvas');
                // three.js already holds the context: getContext returns it (null if it were WebGL1)
                const gl = c.getContext('webgl2');
                return gl !== null && typeof gl.getParameter === 'function'; }""")
            assert ok
            # viser's control panel is minimised: its open button shows, its scene tree does not
            for f in (fa, fb):
                f.get_by_role("button", name="Expand panel").wait_for(timeout=60000)
                assert "Scene tree" not in _scene_tree_text(f)
            # a short fit in page A only
            pa.get_by_text("3 · Fit settings").first.click()
            for label, value in {"Population": 20, "Max generations": 5, "Min generations": 0,
                                 "Restarts": 1}.items():
                box = pa.get_by_label(label, exact=True)
                box.fill(str(value))
                box.press("Enter")
            pa.get_by_role("button", name="▶ Run fit").click()
            pa.get_by_text("See the Result tab").first.wait_for(timeout=120000)
            # the page brings up the Result tab after that line: a click before would be undone
            active_tab(pa, "Result")
            pa.get_by_text("3-D view", exact=True).first.click()
            active_tab(pa, "3-D view")
            pa.get_by_text(TIME_LINE).first.wait_for(timeout=60000)   # the player knows the arc
            # the legend, never over the scene (below it at 1280 px: viser needs 576 px or more)
            legend = pa.locator(".legend3d").first
            legend.get_by_text("Sun direction").first.wait_for(timeout=60000)
            for text in ("nadir", "Earth", "body axes", "solar panels: model current"):
                assert legend.get_by_text(text).first.is_visible(), text
            assert legend.get_by_text("antenna").count() == 0          # method S draws no antenna
            lb, fbox = legend.bounding_box(), el_a.bounding_box()
            assert lb["x"] >= fbox["x"] + fbox["width"] - 1 or lb["y"] >= fbox["y"] + fbox["height"] - 1, \
                (lb, fbox)
            # the active panel colour is the solid button, the other one outlined (white)
            bg = {name: pa.locator(".panel-colours .bk-btn", has_text=name).first.evaluate(
                "e => getComputedStyle(e).backgroundColor") for name in ("model", "measured")}
            assert bg["model"] == "rgb(31, 95, 168)" and bg["measured"] == "rgb(255, 255, 255)", bg
            # every player control is labelled
            for name in ("◀ Step back", "▶ Play", "Step forward ▶"):
                assert pa.get_by_role("button", name=name).is_visible(), name
            assert pa.get_by_label("Speed").is_visible()
            # each camera preset moves the view the browser draws
            pa.wait_for_timeout(1500)
            for name, key in (("Nadir view", "nadir"), ("Whole Earth", "earth"), ("Sun view", "sun")):
                before = _frame_image(el_a, art / "viz3d_before_preset.png")
                pa.get_by_role("button", name=name).click()
                _wait_until(pa, lambda before=before, key=key: _changed_fraction(
                    before, _frame_image(el_a, art / f"viz3d_preset_{key}.png")) > 0.01, what=name)
            pa.screenshot(path=str(art / "viz3d_tab_1280x800.png"))
            pa.set_viewport_size({"width": 1920, "height": 1080})

            def beside():      # the legend beside the scene, with room (once the layout follows the window)
                lb, fbox = legend.bounding_box(), el_a.bounding_box()
                return lb["x"] >= fbox["x"] + fbox["width"] - 1
            _wait_until(pa, beside, what="the legend beside the scene at 1920 px")
            pa.screenshot(path=str(art / "viz3d_tab_1920x1080.png"))
            pa.set_viewport_size({"width": 1280, "height": 800})
            # viser's panel opens on request and lists page A's spacecraft
            fa.get_by_role("button", name="Expand panel").click()
            _wait_until(pa, lambda: "spacecraft" in _scene_tree_text(fa), what="A's scene tree")
            pa.screenshot(path=str(art / "viz3d_tab_after_fit.png"))
            # the player moves the attitude the browser draws: the camera and the
            # scene are static, so the iframe's image changes only when the body
            # turns (and its panels recolour). Control: two frames without a move.
            # Wait for the picture to settle first (the camera preset's move and
            # late textures), so that "still" is rendering noise only.
            frames = _settled_frames(pa, el_a, art / "viz3d_t0.png", art / "viz3d_t0_again.png",
                                     "a settled 3-D picture")
            img1 = frames[-1]
            pa.get_by_label("Speed").select_option("10×")
            pa.get_by_role("button", name="▶ Play").click()
            pa.get_by_role("button", name="‖ Pause").wait_for(timeout=60000)

            def far_enough():
                m = TIME_LINE.search(_time_line(pa))
                return m is not None and int(m.group(1)) >= 0.3 * int(m.group(2))
            _wait_until(pa, far_enough, what="the player at 30 % of the arc")
            pa.get_by_role("button", name="‖ Pause").click()
            pa.get_by_role("button", name="▶ Play").wait_for(timeout=60000)
            lines = [_time_line(pa)]

            def stopped():
                lines.append(_time_line(pa))
                return lines[-1] == lines[-2]
            _wait_until(pa, lambda: (pa.wait_for_timeout(1000), stopped())[1], what="the player paused")
            # the paused frame drawn: two pictures alike
            img2 = _settled_frames(pa, el_a, art / "viz3d_t_later.png", art / "viz3d_t_later.png",
                                   "the paused 3-D picture")[-1]
            still, moved = _changed_fraction(frames[-2], img1), _changed_fraction(img1, img2)
            assert moved > 2 * SETTLED, (still, moved)
            # page B never received page A's spacecraft
            fb.get_by_role("button", name="Expand panel").click()
            _wait_until(pb, lambda: "Scene tree" in _scene_tree_text(fb), what="B's scene tree")
            pb.wait_for_timeout(1000)
            pb.screenshot(path=str(art / "viz3d_other_session.png"))
            assert "spacecraft" not in _scene_tree_text(fb)
        finally:
            b.close()
