import os

os.environ.setdefault("MUJOCO_GL", "egl")

from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import pytest  # noqa: E402
from rerun.chunk import RrdReader  # noqa: E402

from skyfed.wiring import rendering as render_rollout  # noqa: E402


def rows_by_entity(path: Path) -> dict[str, int]:
    rows: dict[str, int] = {}
    for chunk in RrdReader(path).stream():
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    return rows


def test_rollout_writes_a_decodable_video_and_a_readable_recording(tmp_path):
    args = render_rollout.Args(policy="manual", uav=1, backend="kinematic", slots=4, width=96, height=72,
                               fps=5.0, rerun=True, still=2, out=tmp_path, n_uavs=2)
    summary = render_rollout.main(args)
    cap = cv2.VideoCapture(summary["video"])
    n, sizes = 0, set()
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        n += 1
        sizes.add(frame.shape)
    cap.release()
    assert n == 4 and sizes == {(72, 96, 3)}
    assert cv2.imread(str(tmp_path / "still.png")).shape == (72, 96, 3)
    rows = rows_by_entity(tmp_path / "rollout.rrd")
    for entity in ("/area/buildings", "/area/border"):
        assert rows.get(entity, 0) >= 1
    for entity in ("/area/uav", "/area/trajectory", "/area/ues", "/area/rays",
                   "/metrics/eta", "/metrics/coverage", "/metrics/energy_kj"):
        assert rows.get(entity) == 4, entity


def test_rollout_states_the_real_size_and_an_overwrite_drops_old_extras(tmp_path):
    """A rerun into the folder without --rerun / --still removes the earlier rollout.rrd and still.png."""
    base = dict(policy="random", backend="kinematic", slots=2, width=34, height=26, fps=240.0, out=tmp_path,
                n_uavs=1)
    render_rollout.main(render_rollout.Args(rerun=True, still=2, **base))
    assert {"rollout.rrd", "still.png"} <= set(os.listdir(tmp_path))
    summary = render_rollout.main(render_rollout.Args(overwrite=True, **base))
    assert sorted(os.listdir(tmp_path)) == ["manifest.json", "provenance.json", "render.json", "rollout.mp4"]
    assert summary["rerun"] is None and summary["still"] is None
    cap = cv2.VideoCapture(str(tmp_path / "rollout.mp4"))
    ok, frame = cap.read()
    cap.release()
    assert ok and frame.shape == (summary["height"], summary["width"], 3) == (26, 34, 3)


@pytest.mark.parametrize("change, message", [
    (dict(uav=5), "--uav must be an integer in [0, 1]"), (dict(fps=0.0), "--fps"),
    (dict(policy="sac"), "valid: random, manual"), (dict(camera="side"), "valid: chase, top"),
    (dict(width=0), "--width"), (dict(width=63, height=47), "--width must be an even number"),
    (dict(still=3), "--still must be an integer in [1, 2]"),
])
def test_rollout_rejects_bad_arguments(tmp_path, capsys, change, message):
    kwargs = dict(slots=2, width=64, height=48, out=tmp_path / "out", n_uavs=2, backend="kinematic")
    kwargs.update(change)
    with pytest.raises(SystemExit) as e:
        render_rollout.main(render_rollout.Args(**kwargs))
    assert e.value.code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_a_rollout_over_a_shared_area_renders(tmp_path):
    args = render_rollout.Args(policy="manual", uav=1, backend="mujoco", slots=3, width=96, height=72, fps=5.0,
                               out=tmp_path, n_uavs=2, uavs_per_area=2, camera="top")
    summary = render_rollout.main(args)
    cap = cv2.VideoCapture(summary["video"])
    frames = 0
    while cap.read()[0]:
        frames += 1
    cap.release()
    assert frames == 3
