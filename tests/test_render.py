"""Off-screen rendering: frames, projection, decorations, video, argument checks.

Runs headless on a CPU (EGL through Mesa's llvmpipe); frames are kept small.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from mjsim.city import City  # noqa: E402
from mjsim.fleet import paper_fleet  # noqa: E402
from mjsim.render import CAMERAS, MAX_SIDE, FleetRenderer, RenderFrame, render_video  # noqa: E402

W, H = 160, 120
START = np.array([[250.0, 250.0]])
#: One building, away from the start cell and its circles; its top is 110 m up.
BOX = (380.0, 300.0, 30.0, 30.0)
BOX_H = 110.0


def one_box_city(cx=BOX[0], cy=BOX[1]) -> City:
    return City(boxes=np.array([[cx, cy, BOX[2], BOX[3]]]), heights=np.array([BOX_H]))


@pytest.fixture(scope="module")
def renderer():
    r = FleetRenderer(paper_fleet(1), [one_box_city()], W, H)
    yield r
    r.close()


@pytest.fixture(scope="module")
def moved():
    """The same fleet with the building moved far away from where it was."""
    r = FleetRenderer(paper_fleet(1), [one_box_city(100.0, 100.0)], W, H)
    yield r
    r.close()


def is_building(rgb) -> bool:
    """The building's material (0.62, 0.62, 0.66) stays grey, blue >= green, when lit;
    the ground's checker (0.32, 0.36, 0.30) is green over blue by ~15 levels."""
    r, g, b = (int(c) for c in rgb)
    return abs(r - g) <= 8 and b >= g - 3 and g >= r - 3


def full_frame(k: int = 100, seed: int = 0) -> RenderFrame:
    rng = np.random.default_rng(seed)
    return RenderFrame(
        uav_xy=START, uav_vel=np.array([[4.0, 1.0]]),
        ranges=np.array([[30.0, 76.0, 50.0, 76.0, 20.0, 76.0, 76.0, 60.0]]),
        ue_xy=rng.uniform(0, 500, (1, k, 2)), ue_backlog=rng.uniform(0, 1e6, (1, k)),
        ue_covered=rng.random((1, k)) < 0.5,
        hud={"slot": 12, "action": "north", "eta": 0.12345, "coverage": 0.5, "energy": 1234.5})


@pytest.mark.parametrize("camera", sorted(CAMERAS))
def test_small_frame_is_not_blank(renderer, camera):
    img = renderer.render(0, full_frame(), camera)
    assert img.shape == (H, W, 3) and img.dtype == np.uint8
    assert img.std() > 10.0
    # Several distinct colours: ground, building, UEs, circles, HUD.
    assert len(np.unique(img.reshape(-1, 3) // 32, axis=0)) >= 5


def test_chase_camera_looks_at_the_uav(renderer):
    for vel in (None, np.array([[-3.0, 5.0]])):
        renderer.render(0, RenderFrame(uav_xy=START, uav_vel=vel), "chase")
        px, py = renderer.project(0, np.r_[renderer.origins[0] + START[0], 75.0])
        assert px == pytest.approx(W / 2, abs=0.5) and py == pytest.approx(H / 2, abs=0.5)


def test_building_pixels_where_projected_top(renderer, moved):
    frame = RenderFrame(uav_xy=START)
    img = renderer.render(0, frame, "top")
    top = np.r_[renderer.origins[0] + BOX[:2], BOX_H]
    px, py = renderer.project(0, top)
    assert 0 <= px < W and 0 <= py < H
    pix = img[int(py), int(px)]
    assert is_building(pix), pix
    ground = moved.render(0, frame, "top")[int(py), int(px)]
    assert not is_building(ground), ground
    assert np.abs(pix.astype(int) - ground).sum() > 60


def test_building_pixels_where_projected_chase():
    # A box ahead-left of the UAV, looked at through the chase camera (perspective,
    # heading +x); the sight line to the face point crosses flight altitude inside
    # the coverage circle, so no circle line covers it.
    box = (300.0, 320.0, 20.0, 20.0)
    point = (box[0] - box[2] / 2, box[1], 40.0)  # centre of the face towards the camera, 40 m up
    pixels = []
    for cx in (box[0], 100.0):
        city = City(boxes=np.array([[cx, box[1], box[2], box[3]]]), heights=np.array([90.0]))
        with FleetRenderer(paper_fleet(1), [city], W, H) as r:
            img = r.render(0, RenderFrame(uav_xy=START), "chase")
            px, py = r.project(0, np.r_[r.origins[0] + point[:2], point[2]])
            assert 0 <= px < W and 0 <= py < H
            pixels.append(img[int(py), int(px)])
    assert is_building(pixels[0]), pixels[0]
    assert not is_building(pixels[1]), pixels[1]


def test_ues_drawn_where_projected_and_coloured_by_backlog(renderer):
    ues = np.array([[[300.0, 270.0], [310.0, 215.0]]])
    frame = RenderFrame(uav_xy=START, ue_xy=ues, ue_backlog=np.array([[1e6, 0.0]]))
    img = renderer.render(0, frame, "chase")
    radius = CAMERAS["chase"].ue_radius  # UE spheres rest on the ground: centres this far up
    px, py = renderer.project(0, np.c_[ues[0] + renderer.origins[0], [radius, radius]])
    assert np.all((px >= 0) & (px < W) & (py >= 0) & (py < H))
    full, empty = (img[int(y), int(x)].astype(int) for x, y in zip(px, py))
    assert full[0] > 150 and full[1] < 80, full  # red at the cap
    assert empty[1] > 150 and empty[0] < 80, empty  # green when empty


def test_video_decodes(renderer, tmp_path):
    frames = [renderer.render(0, RenderFrame(uav_xy=START + [[5.0 * i, 0.0]]), "top") for i in range(5)]
    path = render_video(tmp_path / "sub" / "clip.mp4", frames, fps=10)
    assert os.path.exists(path)
    cap = cv2.VideoCapture(path)
    assert cap.isOpened()
    decoded = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        decoded.append(f)
    cap.release()
    assert len(decoded) == 5
    assert all(f.shape == (H, W, 3) for f in decoded)
    # mp4v is lossy, but the first frame must come back close to what was written.
    assert np.abs(decoded[0][..., ::-1].astype(int) - frames[0]).mean() < 12


@pytest.mark.parametrize("fps", [0, -5, float("nan"), float("inf"), 241, 1e9])
def test_video_rejects_bad_fps(tmp_path, fps):
    with pytest.raises(ValueError, match=r"fps must be a positive number <= 240"):
        render_video(tmp_path / "x.mp4", [np.zeros((H, W, 3), np.uint8)], fps)
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize("h, w, name", [(47, 64, "height"), (48, 63, "width")])
def test_video_refuses_sizes_the_codec_would_crop(tmp_path, h, w, name):
    # mp4v would silently encode 63 x 47 as 62 x 46.
    with pytest.raises(ValueError, match=f"frame {name} must be an even number of pixels"):
        render_video(tmp_path / "x.mp4", [np.zeros((h, w, 3), np.uint8)], 10)
    assert os.listdir(tmp_path) == []


def test_video_of_the_smallest_even_size_decodes_at_that_size(tmp_path):
    path = render_video(tmp_path / "x.mp4", [np.full((2, 4, 3), 200, np.uint8)] * 2, 240)
    cap = cv2.VideoCapture(path)
    ok, frame = cap.read()
    cap.release()
    assert ok and frame.shape == (2, 4, 3)
    assert os.listdir(tmp_path) == ["x.mp4"]  # no temporary left beside it


@pytest.mark.parametrize("width, height", [(0, 120), (160, -1), (MAX_SIDE + 1, 120), (160, 10**6), (160.5, 120)])
def test_bad_resolution(width, height):
    with pytest.raises(ValueError, match=r"(width|height) must be an integer number of pixels in \[1, "):
        FleetRenderer(paper_fleet(1), [one_box_city()], width, height)


@pytest.mark.parametrize("uav", [-1, 1, 7, 0.5, True])
def test_bad_uav_index(renderer, uav):
    with pytest.raises(ValueError, match=r"UAV index must be an integer in \[0, 0\]"):
        renderer.render(uav, RenderFrame(uav_xy=START))
    with pytest.raises(ValueError, match="UAV index"):
        renderer.project(uav, [0.0, 0.0, 0.0])


def test_unknown_camera_lists_valid_ones(renderer):
    with pytest.raises(ValueError, match="unknown camera 'side'; valid: chase, top"):
        renderer.render(0, RenderFrame(uav_xy=START), "side")


def test_bad_frame_shapes(renderer):
    with pytest.raises(ValueError, match=r"uav_xy must have shape \(1, 2\)"):
        renderer.render(0, RenderFrame(uav_xy=np.zeros((2, 2))))
    with pytest.raises(ValueError, match=r"ranges must have shape \(1, 8\)"):
        renderer.render(0, RenderFrame(uav_xy=START, ranges=np.zeros((1, 4))))
    with pytest.raises(ValueError, match=r"ue_backlog must have shape \(1, 3\)"):
        renderer.render(0, RenderFrame(uav_xy=START, ue_xy=np.zeros((1, 3, 2)), ue_backlog=np.zeros((1, 2))))


def test_kinematic_rollout_renders():
    """A kinematic-backend rollout (no MuJoCo model of its own) renders from its states."""
    from mjsim.sim import FleetSim

    specs, cities = paper_fleet(2), [one_box_city(), one_box_city(120.0, 400.0)]
    sim = FleetSim(specs, cities, backend="kinematic")
    state = sim.reset(seed=0)
    with FleetRenderer(specs, cities, W, H) as r:
        for _ in range(3):
            state = sim.step(np.zeros(2, int))
            img = r.render(1, RenderFrame.from_sim(state, hud={"slot": state.slot}), "top")
            assert img.shape == (H, W, 3) and img.std() > 10


def test_a_shared_area_is_one_tile_in_the_renderer():
    r = FleetRenderer(paper_fleet(4), [City(), City(), City(), City()], 64, 48, uavs_per_area=2)
    np.testing.assert_array_equal(r.origins[0], r.origins[1])
    assert not np.array_equal(r.origins[1], r.origins[2])
