"""Tests of vtc_drake.output.visualization: the meshcat scene, its recording and the static HTML."""

from __future__ import annotations

import math
import re
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import FIND_NODE_JS, SCENE_HELPERS_JS, launch_chromium

from vtc_drake.output.visualization import (
    ArmScene,
    animate_live,
    planar_forward_kinematics,
    record_html,
    start_meshcat,
)

DEVICE_LENGTHS = (0.1356, 0.0877)  # paper, m
PROXY_LENGTHS = (1.356, 0.877)  # paper, m
WALLS = [(0, 0.8, +1), (1, 1.0, +1)]


@pytest.fixture(scope="module")
def meshcat():
    return start_meshcat()


@pytest.fixture
def scene(meshcat):
    return ArmScene(
        meshcat, device_lengths=DEVICE_LENGTHS, proxy_lengths=PROXY_LENGTHS, walls=WALLS
    )


def _synthetic_motion(duration: float = 2.0, rate: float = 1000.0):
    """Device sweeping into two joint-space walls; the proxy stops at them (2 joints)."""
    t = np.arange(0.0, duration, 1.0 / rate)
    q_device = np.stack(
        [0.5 + 0.5 * np.sin(2 * np.pi * 0.5 * t), 0.8 + 0.4 * np.sin(2 * np.pi * 0.7 * t)], axis=1
    )
    walls = np.array([0.8, 1.0])
    penetration = np.maximum(q_device - walls, 0.0)
    contact = -5.0 * penetration
    q_proxy = np.minimum(q_device, walls) + 0.1 * penetration
    return t, q_device, q_proxy, contact


@pytest.fixture(scope="module")
def recorded_html(tmp_path_factory):
    meshcat = start_meshcat()
    scene = ArmScene(
        meshcat, device_lengths=DEVICE_LENGTHS, proxy_lengths=PROXY_LENGTHS, walls=WALLS
    )
    path = tmp_path_factory.mktemp("html") / "sub" / "motion.html"
    return record_html(scene, *_synthetic_motion(), path, fps=30)


# ------------------------------------------------------------------ kinematics


@pytest.mark.parametrize(
    ("q", "tip"),
    [
        ((0.0, 0.0), (2.0 + 1.0, 0.0)),
        ((math.pi / 2, 0.0), (0.0, 3.0)),
        ((0.0, math.pi / 2), (2.0, 1.0)),
        ((math.pi / 2, -math.pi / 2), (1.0, 2.0)),
        ((math.pi, math.pi), (-2.0 + 1.0, 0.0)),
    ],
)
def test_planar_forward_kinematics_matches_reference_tips(q, tip):
    points, theta = planar_forward_kinematics((2.0, 1.0), q)
    np.testing.assert_allclose(points[0], (0.0, 0.0))
    np.testing.assert_allclose(points[-1], tip, atol=1e-12)
    np.testing.assert_allclose(theta, np.cumsum(q))


# ------------------------------------------------------------------ scene


def test_start_meshcat_serves_on_localhost_only(meshcat):
    assert meshcat.web_url().startswith("http://localhost:")


def test_scene_tree_contains_device_proxy_walls_and_arrows(scene, meshcat):
    for arm in ("device", "proxy"):
        for i in range(2):
            assert meshcat.HasPath(f"/vtc/{arm}/link{i}")
            assert meshcat.HasPath(f"/vtc/{arm}/link{i}/body")
    assert meshcat.HasPath("/vtc/walls/wall0")
    assert meshcat.HasPath("/vtc/walls/wall1")
    assert meshcat.HasPath("/vtc/proxy/force0/shaft")
    assert not meshcat.HasPath("/vtc/device/link2")


def test_device_is_drawn_scaled_to_the_proxy_by_default(scene):
    assert scene.device_scale == pytest.approx(sum(PROXY_LENGTHS) / sum(DEVICE_LENGTHS))
    assert scene.device_scale == pytest.approx(10.0)


def test_prefix_separates_two_scenes_in_one_viewer(meshcat):
    ArmScene(meshcat, device_lengths=(0.1,), proxy_lengths=(1.0,), prefix="other")
    assert meshcat.HasPath("/other/device/link0")
    assert meshcat.HasPath("/other/proxy/link0")


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"q_device": [0.0], "q_proxy": [0.0, 0.0]}, "q_device"),
        ({"q_device": [0.0, 0.0], "q_proxy": [0.0, np.nan]}, "q_proxy"),
        ({"q_device": [0.0, 0.0], "q_proxy": [0.0, 0.0], "contact_force": [1.0]}, "contact_force"),
    ],
)
def test_set_pose_rejects_bad_input_naming_the_argument(scene, kwargs, match):
    with pytest.raises(ValueError, match=match):
        scene.set_pose(**kwargs)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"device_lengths": (0.1, 0.1), "proxy_lengths": (1.0,)}, "proxy_lengths"),
        ({"device_lengths": (0.1, -0.1), "proxy_lengths": (1.0, 1.0)}, "device_lengths"),
        ({"device_lengths": (0.1,), "proxy_lengths": (1.0,), "walls": [(1, 0.0, 1)]}, "walls"),
        ({"device_lengths": (0.1,), "proxy_lengths": (1.0,), "walls": [(0, 0.0, 0)]}, "side"),
        ({"device_lengths": (0.1,), "proxy_lengths": (1.0,), "device_scale": 0.0}, "device_scale"),
    ],
)
def test_scene_rejects_bad_configuration_naming_the_argument(meshcat, kwargs, match):
    with pytest.raises(ValueError, match=match):
        ArmScene(meshcat, **kwargs)


def test_record_rejects_log_of_mismatched_shape(scene, tmp_path):
    t, qd, qp, f = _synthetic_motion(0.1)
    with pytest.raises(ValueError, match="q_proxy"):
        record_html(scene, t, qd, qp[:-1], f, tmp_path / "x.html")
    with pytest.raises(ValueError, match="t must be strictly increasing"):
        record_html(scene, t[::-1], qd, qp, f, tmp_path / "x.html")
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------ recording


def test_recording_a_short_motion_writes_self_contained_html(recorded_html):
    path = Path(recorded_html)
    assert path.name == "motion.html"
    html = path.read_text(encoding="utf-8")
    assert html.lstrip().lower().startswith("<!doctype html") or "<html" in html[:500].lower()
    assert "MeshCat.Viewer" in html
    assert re.search(r"<script[^>]*\bsrc=", html) is None  # self-contained: no external scripts
    assert re.search(r"<link[^>]*\bhref=", html) is None
    assert 500_000 < path.stat().st_size < 10_000_000
    assert [p.name for p in path.parent.iterdir()] == ["motion.html"]  # no temp file left


def test_recording_without_contact_forces_is_allowed(scene, tmp_path):
    t, qd, qp, _f = _synthetic_motion(0.5)
    path = record_html(scene, t, qd, qp, None, tmp_path / "free.html", fps=10)
    assert path.stat().st_size > 500_000


# ------------------------------------------------------------------ browser


def _open_replay(browser, path):
    """A page on a saved meshcat replay, once its recording is decoded: ``(page, errors)``
    (the page's JavaScript errors, collected from then on)."""
    page = browser.new_page(viewport={"width": 1000, "height": 700})
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.goto(Path(path).resolve().as_uri())
    # The page's `var viewer = new MeshCat.Viewer(...)` is a global; the scene commands are
    # decoded asynchronously (fetch of a data: URL), so wait for the recording.
    page.wait_for_function(
        "() => window.viewer && viewer.animator && viewer.animator.actions.length > 0",
        timeout=30_000,
    )
    return page, errors


@pytest.mark.slow
def test_static_html_shows_device_and_proxy_in_headless_chromium(recorded_html):
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
    with sync_api.sync_playwright() as pw:
        browser = launch_chromium(pw)
        try:
            page, errors = _open_replay(browser, recorded_html)
            result = page.evaluate(
                "(findSrc) => {" + SCENE_HELPERS_JS + """
                  viewer.animator.pause();
                  viewer.animator.seek(0.0);
                  const tip0 = worldX(["vtc", "device", "link1"]);
                  const arrowAt0 = find(["vtc", "proxy", "force0"]).object.visible;
                  viewer.animator.seek(0.5);  // deepest contact with the joint-0 wall
                  const tip1 = worldX(["vtc", "device", "link1"]);
                  const arrowAt05 = find(["vtc", "proxy", "force0"]).object.visible;
                  return {
                    top: Object.keys(find(["vtc"]).children),
                    deviceMeshes: meshes(find(["vtc", "device"])),
                    proxyMeshes: meshes(find(["vtc", "proxy"])),
                    proxyByName: viewer.scene.getObjectByName("proxy") !== undefined,
                    deviceByName: viewer.scene.getObjectByName("device") !== undefined,
                    duration: viewer.animator.duration,
                    moved: Math.hypot(tip1[0] - tip0[0], tip1[1] - tip0[1], tip1[2] - tip0[2]),
                    arrowAt0, arrowAt05,
                  };
                }""",
                FIND_NODE_JS,
            )
            page.wait_for_timeout(300)
            page.screenshot(path="/tmp/meshcat_shot.png")
        finally:
            browser.close()
    assert errors == []
    assert {"device", "proxy", "walls", "base"} <= set(result["top"])
    assert result["deviceByName"] and result["proxyByName"]
    # two links x (box + joint cylinder) for the device; the proxy adds two arrows (shaft + head)
    assert result["deviceMeshes"] == 4
    assert result["proxyMeshes"] == 8
    assert result["duration"] == pytest.approx(2.0, abs=0.1)
    assert result["moved"] > 0.05  # the recorded animation moves the arms
    assert result["arrowAt0"] is False and result["arrowAt05"] is True


def test_live_animation_follows_the_requested_realtime_rate(scene):
    t, qd, qp, f = _synthetic_motion(0.5)
    start = time.perf_counter()
    animate_live(scene, t, qd, qp, f, realtime_rate=2.0)
    elapsed = time.perf_counter() - start
    assert elapsed > 0.2  # 0.5 s of log at twice real time: paced, not as fast as possible


# ------------------------------------------------------------------ geometric environments
@pytest.fixture(scope="module")
def elbow_html(tmp_path_factory):
    from vtc_drake.scenarios import get_scenario
    from vtc_drake.loop.simulate import simulate
    from vtc_drake.output.visualization import record_result_html

    s = get_scenario("elbow-contact")
    s.duration = 2.5
    r = simulate(s)
    path = tmp_path_factory.mktemp("geo") / "elbow.html"
    return record_result_html(r, path, meshcat=start_meshcat()), r


def test_objects_and_the_proxy_geometry_are_drawn_from_scenegraph_in_chromium(elbow_html):
    """The recording of `elbow-contact` has Drake's MeshcatVisualizer tree of the proxy's
    SceneGraph (its link capsules and the obstacle) and the contact arrow of the (obstacle,
    link 1) pair, hidden before contact and shown, pointing along the contact normal, during
    the hold."""
    path, r = elbow_html
    t_hold = 2.3
    k = int(np.searchsorted(r.t, t_hold))
    assert r.contact_force[k, 0] > 0 and r.contact_force[0, 0] == 0
    normal = r.objects["obstacle"]["force"][k] / np.linalg.norm(r.objects["obstacle"]["force"][k])
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
    with sync_api.sync_playwright() as pw:
        browser = launch_chromium(pw)
        try:
            page, errors = _open_replay(browser, path)
            result = page.evaluate(
                "(args) => { const findSrc = args[0];" + SCENE_HELPERS_JS + """
                  viewer.animator.pause();
                  const arrow = ["vtc", "geometry_contacts", "pair0"];
                  viewer.animator.seek(0.0);
                  const before = find(arrow).object.visible;
                  viewer.animator.seek(args[1]);
                  const during = find(arrow).object.visible;
                  const node = find(arrow).object;
                  node.updateMatrixWorld(true);
                  const e = node.matrixWorld.elements;  // local +z: the arrow's direction
                  const geo = find(["drake", "vtc", "geometry"]);
                  const names = [];
                  const walk = (n, p) => { for (const [k, c] of Object.entries(n.children))
                                              { names.push(p + "/" + k); walk(c, p + "/" + k); } };
                  walk(geo, "");
                  return {before, during, z: [e[8], e[9], e[10]], names,
                          meshes: meshes(geo)};
                }""",
                [FIND_NODE_JS, t_hold],
            )
            page.screenshot(path="/tmp/meshcat_geometry_shot.png")
        finally:
            browser.close()
    assert errors == []
    joined = " ".join(result["names"])
    assert "obstacle" in joined and "link1" in joined and "link2" in joined
    assert result["meshes"] >= 3  # two link capsules and the sphere
    assert result["before"] is False and result["during"] is True
    # meshcat's root turns Drake's z-up world into three.js's y-up one: (x, y, z) → (x, z, −y)
    z = np.array(result["z"]) / np.linalg.norm(result["z"])
    np.testing.assert_allclose(z, [normal[0], normal[2], -normal[1]], atol=1e-6)


def test_the_live_scene_draws_objects_and_contact_arrows_while_simulating(meshcat):
    """`simulate(..., meshcat=...)` with objects adds Drake's MeshcatVisualizer on the
    proxy's geometry and shows the contact arrow while the elbow presses the obstacle."""
    from vtc_drake.scenarios import get_scenario
    from vtc_drake.loop.simulate import simulate

    meshcat.Delete()
    s = get_scenario("elbow-contact")
    s.duration = 2.0
    r = simulate(s, meshcat=meshcat)
    assert r.contact_force[-1, 0] > 0  # pressing at the end
    # MeshcatVisualizer's tree: the anchored obstacle and the proxy's link capsules
    assert meshcat.HasPath("/drake/vtc/geometry/object0:obstacle")
    assert meshcat.HasPath("/drake/vtc/geometry/planar_chain/link1")
    assert meshcat.HasPath("/vtc/geometry_contacts/pair0")


# ------------------------------------------------------------------ the page around the scene
@pytest.mark.slow
def test_a_replay_names_its_scenario_and_carries_a_legend_in_chromium(elbow_html, tmp_path):
    """The replay's tab is titled with the scenario and coupling; a legend (top left, inside
    the window) names what is drawn; ``view="top"`` puts the camera straight above the arm's
    plane."""
    from vtc_drake.output.visualization import replay_title

    path, r = elbow_html
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
    mc = start_meshcat()
    top = ArmScene(mc, device_lengths=DEVICE_LENGTHS, proxy_lengths=PROXY_LENGTHS,
                   walls=WALLS, view="top")
    top_path = record_html(top, *_synthetic_motion(0.3), tmp_path / "top.html", fps=10,
                           title="top view")
    with sync_api.sync_playwright() as pw:
        browser = launch_chromium(pw)
        try:
            page, errors = _open_replay(browser, path)
            title = page.title()
            legend = page.inner_text("#vtc-legend")
            box = page.locator("#vtc-legend").bounding_box()
            page.screenshot(path=str(tmp_path / "legend.png"))
            page2, errors2 = _open_replay(browser, top_path)
            cam = page2.evaluate("""() => {
                const c = viewer.camera; c.updateMatrixWorld();
                const p = new c.position.constructor(); c.getWorldPosition(p);
                const d = new c.position.constructor(); c.getWorldDirection(d);
                return {dir: [d.x, d.y, d.z]};
            }""")
        finally:
            browser.close()
    assert errors == [] and errors2 == []
    assert title == replay_title(r.scenario) and "elbow-contact" in title
    for word in ("device", "proxy", "contact force", "objects", "the hand's target"):
        assert word in legend, legend
    assert box and box["x"] >= 0 and box["y"] >= 0 and box["x"] + box["width"] < 1000
    # three.js is y-up (meshcat turns its z-up world onto it): straight down is −y there
    d = np.array(cam["dir"])
    assert d[1] < -0.999, d


def test_the_hand_target_is_drawn_when_asked_and_follows_its_samples(meshcat, tmp_path):
    """``hand_target``: a third arm at q_h; a recording takes q_h per sample (checked for
    shape); a scene without it draws none."""
    from vtc_drake.scenarios import contact_task
    from vtc_drake.output.visualization import hand_targets

    scene = ArmScene(meshcat, device_lengths=DEVICE_LENGTHS, proxy_lengths=PROXY_LENGTHS,
                     hand_target=True, prefix="withhand")
    assert meshcat.HasPath("/withhand/hand/link0") and scene.draws_hand
    t, qd, qp, f = _synthetic_motion(0.2)
    with pytest.raises(ValueError, match="q_hand"):
        record_html(scene, t, qd, qp, f, tmp_path / "x.html", q_hand=qd[:-1])
    record_html(scene, t, qd, qp, f, tmp_path / "h.html", q_hand=qp + 0.1, fps=10)
    plain = ArmScene(meshcat, device_lengths=DEVICE_LENGTHS, proxy_lengths=PROXY_LENGTHS,
                     prefix="nohand")
    assert not meshcat.HasPath("/nohand/hand/link0") and not plain.draws_hand
    s = contact_task("vc")
    qh = hand_targets(s, [0.0, 1.2, 2.0])  # the waypoints: rest, then 1.75 rad on joint 0
    np.testing.assert_allclose(qh[0], [0.0, 0.0])
    np.testing.assert_allclose(qh[1], [1.75, 0.0])


@pytest.mark.parametrize("backend", ["fast", "python"])
def test_the_live_scene_draws_the_hands_target_from_the_loop(meshcat, backend):
    """Live, the hand's target comes from the loop itself: the fast backend's trajectory
    source (which `vtc play` moves), or the scenario's trajectory at the time (python)."""
    from vtc_drake.scenarios import contact_task
    from vtc_drake.loop.diagram import build_diagram
    from vtc_drake.models.hand import HandTrajectory

    s = contact_task("vc")
    d = build_diagram(s, meshcat=meshcat, backend=backend)
    vis = d.GetSubsystemByName("visualizer")
    seen = []
    vis._scene.set_pose = lambda qd, qp, f=None, q_hand=None, **kw: seen.append(q_hand)
    ctx = d.CreateDefaultContext()
    ctx.SetTime(1.2)
    vis.ForcedPublish(vis.GetMyContextFromRoot(ctx))
    expected = HandTrajectory(s.human.waypoints)(1.2)
    np.testing.assert_allclose(seen[-1], expected, atol=1e-12)
    assert (backend == "fast") == vis.HasInputPort("hand_target")


# ------------------------------------------------------------------ the live page, half-spaces
def _not_uniform(png: bytes, box) -> float:
    """The spread (standard deviation over the pixels, 0-255) of a screenshot's region."""
    import io

    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(png)).convert("L"), dtype=float)
    x, y, w, h = (int(round(v)) for v in box)
    return float(img[y:y + h, x:x + w].std())


@pytest.mark.slow
def test_the_live_page_draws_the_scene_under_its_title_and_legend_in_chromium(tmp_path):
    """``write_live_page``: the title and the legend are a bar along the top, and the live
    scene (meshcat's page in an iframe) fills the window under it: the iframe and meshcat's
    canvas in it span the rest of the viewport, and what they show is not blank."""
    from vtc_drake.output.visualization import legend_entries, write_live_page

    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
    mc = start_meshcat()
    scene = ArmScene(mc, device_lengths=DEVICE_LENGTHS, proxy_lengths=PROXY_LENGTHS,
                     walls=WALLS)
    scene.set_pose([0.4, 0.6], [0.4, 0.5])
    page_path = write_live_page(mc, "live: test scene", legend_entries(scene),
                                copy_to=tmp_path / "view.html")
    assert ".vtc-tmp" not in str(page_path) and page_path.is_file()
    assert (tmp_path / "view.html").read_text() == page_path.read_text()
    with sync_api.sync_playwright() as pw:
        browser = launch_chromium(pw)
        try:
            page = browser.new_page(viewport={"width": 1000, "height": 700})
            page.goto(page_path.as_uri())
            frame = page.frame_locator("#vtc-live")
            frame.locator("canvas").first.wait_for(state="attached", timeout=30_000)
            page.wait_for_timeout(1500)  # the scene arrives over meshcat's websocket
            boxes = page.evaluate("""() => {
                const r = (id) => { const b = document.getElementById(id).getBoundingClientRect();
                                    return [b.x, b.y, b.width, b.height]; };
                return {legend: r('vtc-legend'), iframe: r('vtc-live'), title: document.title,
                        legendText: document.getElementById('vtc-legend').innerText};
            }""")
            canvas = page.frames[1].evaluate(
                "() => { const c = document.querySelector('canvas');"
                " return [c.clientWidth, c.clientHeight]; }")
            shot = page.screenshot(path=str(tmp_path / "live.png"))
        finally:
            browser.close()
    legend, iframe = boxes["legend"], boxes["iframe"]
    assert boxes["title"] == "live: test scene"
    assert "live: test scene" in boxes["legendText"] and "proxy" in boxes["legendText"]
    assert legend[1] == 0 and 0 < legend[3] < 120  # a bar along the top
    assert iframe[1] == pytest.approx(legend[1] + legend[3], abs=1.5)  # the scene under it
    assert iframe[2] == 1000 and iframe[3] == pytest.approx(700 - iframe[1], abs=1.5)
    assert canvas[0] == pytest.approx(iframe[2], abs=2) and canvas[1] == pytest.approx(
        iframe[3], abs=2)  # meshcat's viewer fills the iframe
    assert _not_uniform(shot, iframe) > 5  # the arms, the grid: not one blank colour


def test_a_half_space_is_drawn_and_drakes_warning_about_it_is_not_passed_on(meshcat, caplog):
    """Meshcat draws no HalfSpace: ``GeometryScene`` draws tip-wall's tilted wall itself
    (its pose and size are checked in Chromium, below), so Drake's "does not display
    HalfSpace" warning is not passed on; a scene without half-spaces draws none."""
    import logging

    from vtc_drake.scenarios import get_scenario
    from vtc_drake.output.visualization import GeometryScene

    meshcat.Delete()
    with caplog.at_level(logging.WARNING, logger="drake"):
        gs = GeometryScene(meshcat, get_scenario("tip-wall"))
        gs.set_pose(np.zeros(2))
    assert meshcat.HasPath("/vtc/geometry_half_spaces/object0")
    assert not [r for r in caplog.records if "HalfSpace" in r.getMessage()]
    other = start_meshcat()
    GeometryScene(other, get_scenario("elbow-contact"))  # a sphere, no half-space
    assert other.HasPath("/vtc/geometry_contacts")
    assert not other.HasPath("/vtc/geometry_half_spaces")


@pytest.mark.slow
def test_the_half_space_is_in_the_recording_and_drawn_in_chromium(tmp_path):
    """``vtc simulate tip-wall --html``'s page has the wall: a mesh at
    ``vtc/geometry_half_spaces/object0`` whose normal is the plane's, its face through the
    plane, and the screenshot shows it (the wall's pixels differ from the empty scene's)."""
    from vtc_drake.scenarios import get_scenario
    from vtc_drake.loop.simulate import simulate
    from vtc_drake.output.visualization import record_result_html

    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
    s = get_scenario("tip-wall").replace(duration=2.5)
    path = record_result_html(simulate(s), tmp_path / "tip.html", meshcat=start_meshcat(),
                              fps=10)
    X = s.objects[0].rigid_pose
    u = X.rotation().matrix()[:, 2]
    with sync_api.sync_playwright() as pw:
        browser = launch_chromium(pw)
        try:
            page, errors = _open_replay(browser, path)
            res = page.evaluate(
                "(findSrc) => {" + SCENE_HELPERS_JS + """
                  viewer.animator.pause(); viewer.animator.seek(2.0);
                  const node = find(["vtc", "geometry_half_spaces", "object0"]);
                  if (!node) return null;
                  let mesh = null;
                  node.object.traverse((o) => { if (o.isMesh) mesh = o; });
                  mesh.updateMatrixWorld(true);
                  const e = mesh.matrixWorld.elements;
                  const p = mesh.geometry.parameters;
                  return {z: [e[8], e[9], e[10]], o: [e[12], e[13], e[14]],
                          size: [p.width, p.height, p.depth], visible: mesh.visible};
                }""", FIND_NODE_JS)
            page.wait_for_timeout(500)
            shot = page.screenshot(path=str(tmp_path / "tip_wall.png"))
            page.evaluate("() => { viewer.set_property(['vtc', 'geometry_half_spaces'], "
                          "'visible', false); viewer.render(); }")  # paused: render it now
            page.wait_for_timeout(500)
            bare = page.screenshot(path=str(tmp_path / "tip_wall_hidden.png"))
        finally:
            browser.close()
    assert errors == []
    assert res is not None and res["visible"]
    # three.js is y-up: Drake's (x, y, z) is (x, z, −y) there
    z = np.array(res["z"]) / np.linalg.norm(res["z"])
    np.testing.assert_allclose(z, [u[0], u[2], -u[1]], atol=1e-6)
    o = np.array(res["o"])
    centre = np.array([o[0], -o[2], o[1]])  # back to Drake's frame
    thick = min(res["size"])
    assert thick < 0.1 * max(res["size"])  # thin
    # the top face (half a thickness along the normal) lies on the plane u·x = u·p
    assert u @ (centre + 0.5 * thick * u) == pytest.approx(u @ X.translation(), abs=1e-6)
    from PIL import Image, ImageChops

    diff = ImageChops.difference(Image.open(tmp_path / "tip_wall.png").convert("RGB"),
                                 Image.open(tmp_path / "tip_wall_hidden.png").convert("RGB"))
    assert diff.getbbox() is not None and shot != bare  # the wall is on screen
    changed = (np.asarray(diff.convert("L")) > 10).mean()
    assert changed > 0.02, changed  # a visible share of the window
