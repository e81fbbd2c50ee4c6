import shutil

import numpy as np
import pytest

from playful.experiment.oracle import _Truth, oracle, scene_state


def test_scene_state_puts_objects_and_target_in_the_camera_frame():
    pose = np.eye(4)
    pose[:3, 3] = [1.0, 0.0, 0.0]  # the camera 1 m along world x, axes aligned
    truth = _Truth(times=np.array([0.0, 0.2]), poses=np.stack([np.eye(4), pose]), gripper=np.array([1.0, 0.25]),
                   objects=np.array([[[0.0, 0.0, 2.0]], [[1.0, 0.0, 2.0]]]), target=np.array([1.0, 1.0, 2.0]))
    state = scene_state(truth, 0.2)
    # object: p, direction, distance; target: the same; object->target: d, direction, distance; gripper
    assert state.shape == (7 * 3 + 1,)
    np.testing.assert_allclose(state[:3], [0, 0, 2])
    np.testing.assert_allclose(state[3:6], [0, 0, 1])
    assert state[6] == pytest.approx(2.0)
    np.testing.assert_allclose(state[7:10], [0, 1, 2])
    np.testing.assert_allclose(state[14:17], [0, 1, 0])
    assert state[-1] == 0.25
    np.testing.assert_allclose(scene_state(truth, 0.0)[:3], [0, 0, 2])  # frame 0: the object at the camera's z


@pytest.mark.slow
def test_the_oracle_beats_the_mean_action_on_the_smoke_benchmark(smoke):
    from playful.experiment.diagnostics import mean_action

    config, _ = smoke
    shards, videos = config.out / "data" / "shards" / "push", config.out / "data" / "videos"
    result = oracle(shards, videos)
    assert result.samples["test"] > 0 and result.features > 22
    assert result.test_mse < 0.9 * mean_action(shards)["test_mse"]  # the true state says where to move


@pytest.mark.slow
def test_the_oracle_names_missing_truth(smoke, tmp_path):
    config, _ = smoke
    shards = config.out / "data" / "shards" / "stack"
    with pytest.raises(ValueError, match="no synthetic truth"):
        oracle(shards, tmp_path)
    shutil.copytree(config.out / "data" / "videos" / "stack" / "train", tmp_path / "stack" / "train")
    with pytest.raises(ValueError, match="has no synthetic truth under"):  # the test rooms' truth is missing
        oracle(shards, tmp_path)
