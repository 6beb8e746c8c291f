import os

os.environ.setdefault("MUJOCO_GL", "egl")

from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import pytest  # noqa: E402
import render_rollout  # noqa: E402
from rerun.chunk import RrdReader  # noqa: E402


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


@pytest.mark.parametrize("change, message", [
    (dict(uav=5), "--uav"), (dict(fps=0.0), "--fps"), (dict(policy="sac"), "valid: random, manual"),
    (dict(camera="side"), "valid: chase, top"),
])
def test_rollout_rejects_bad_arguments(tmp_path, change, message):
    kwargs = dict(slots=2, width=64, height=48, out=tmp_path, n_uavs=2, backend="kinematic")
    kwargs.update(change)
    with pytest.raises(SystemExit, match=message):
        render_rollout.main(render_rollout.Args(**kwargs))


def test_rollout_rejects_a_bad_resolution(tmp_path):
    with pytest.raises(ValueError, match="width"):
        render_rollout.main(render_rollout.Args(slots=2, width=0, height=48, out=tmp_path, n_uavs=2,
                                                backend="kinematic"))
