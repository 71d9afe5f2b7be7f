#!/usr/bin/env python
"""A config.json whose cameras are not in alphabetical order, written by lerobot itself.

lerobot feeds the cameras to the model in the order `config.image_features` lists them — the
order of `input_features` in config.json — and that order sets each image block's place in the
prefix. This writes a PI05Config with an ALOHA-style camera list through lerobot's own
`PI05Config._save_pretrained`, reloads it with lerobot's `PreTrainedConfig.from_pretrained`, and
records the order lerobot then uses:

    crates/policy/tests/fixtures/camera_order/config.json          (lerobot's file)
    crates/policy/tests/fixtures/camera_order/image_features.json  (lerobot's order after reload)

Run: /work/venv/ref/bin/python tools/reference/make_camera_order_fixture.py
"""

import json
from pathlib import Path

from lerobot.configs import FeatureType, PolicyFeature, PreTrainedConfig
from lerobot.policies.pi05.configuration_pi05 import PI05Config

OUT = Path(__file__).resolve().parents[2] / "crates/policy/tests/fixtures/camera_order"
CAMERAS = ["cam_high", "cam_low", "cam_left_wrist", "cam_right_wrist"]


def main():
    OUT.mkdir(parents=True, exist_ok=True)
    features = {
        f"observation.images.{name}": PolicyFeature(type=FeatureType.VISUAL, shape=(3, 224, 224)) for name in CAMERAS
    }
    features["observation.state"] = PolicyFeature(type=FeatureType.STATE, shape=(14,))
    config = PI05Config(
        input_features=features,
        output_features={"action": PolicyFeature(type=FeatureType.ACTION, shape=(14,))},
        device="cpu",
    )
    config._save_pretrained(OUT)  # noqa: SLF001 - lerobot's own writer of config.json
    reloaded = PreTrainedConfig.from_pretrained(OUT)
    order = list(reloaded.image_features)
    assert order != sorted(order), "the fixture must not be alphabetical"
    (OUT / "image_features.json").write_text(json.dumps(order, indent=2) + "\n")
    print("lerobot's camera order:", order)


if __name__ == "__main__":
    main()
