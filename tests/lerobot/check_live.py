"""Loads a LeRobot export with `lerobot`'s own LeRobotDataset and compares it with the
OpenX-Sound dataset it came from: every frame's `observation.audio` against our loader's
causal window, state and action against the steps table, and each decoded video frame
against the source JPEG (H.264 is lossy: PSNR).

    python check_live.py LEROBOT_ROOT OPENX_SOUND_DATASET WINDOW_SECONDS
"""

import io
import sys

import numpy as np
from PIL import Image
from lerobot.datasets.lerobot_dataset import LeRobotDataset

sys.path.insert(0, sys.argv[4] if len(sys.argv) > 4 else "python")
from openx_sound.loader import Dataset  # noqa: E402


def main(root, dataset, window_s):
    lr = LeRobotDataset("local/openx-sound", root=root)
    oxs = Dataset(dataset)
    built = sorted(e["episode_index"] for e in oxs.manifest["episodes"])
    worst_psnr = 99.0
    frames = 0
    for i in range(len(lr)):
        item = lr[i]
        e, t = int(item["episode_index"]), int(item["frame_index"])
        ep = oxs.episode(built[e])
        want = ep.observation(t, tau_sys=0, t_win=window_s).audio_window
        assert np.array_equal(item["observation.audio"].numpy(), want), (e, t)
        assert np.allclose(item["observation.state"].numpy(), ep.steps.column("observation.state")[t].as_py())
        assert np.allclose(item["action"].numpy(), ep.steps.column("action")[t].as_py())
        src = np.asarray(Image.open(io.BytesIO(dict(ep.frames(t))["observation.image"])).convert("RGB"), dtype=np.float64)
        got = item["observation.images.image"].numpy().transpose(1, 2, 0).astype(np.float64) * 255.0
        mse = np.mean((got - src[: got.shape[0], : got.shape[1]]) ** 2)
        worst_psnr = min(worst_psnr, 10 * np.log10(255.0**2 / max(mse, 1e-12)))
        frames += 1
    assert worst_psnr > 30, worst_psnr
    print(f"LeRobotDataset loads the export: {lr.num_episodes} episodes, {frames} frames at {lr.fps} fps; "
          f"observation.audio equals the loader's window at every frame; state and action equal; "
          f"video frames within PSNR >= {worst_psnr:.1f} dB of the source JPEGs")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], sys.argv[3])
