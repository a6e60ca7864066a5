"""Write tests/fixtures/pose-bundle: a small seeded bundle whose controller takes the
``pose`` feature block (the runtime's tests of that block need one; the default bundle has
none). Rebuild with ``python3 tools/make_pose_fixture.py`` (needs tools/requirements.txt).

Small sizes on purpose (latent 32, 32 LSTM cells, 5 components): the tests check the
plumbing, not the network."""

import os
import sys
import tempfile
from dataclasses import asdict

import torch

sys.path.insert(0, os.path.dirname(__file__))
from armpilot_export.export import export_bundle  # noqa: E402
from armpilot_export.model import ArmPilotNet, Config, init_seeded  # noqa: E402

OUT = os.path.join(os.path.dirname(__file__), "..", "tests", "fixtures", "pose-bundle")


def main() -> None:
    cfg = Config(latent_size=32, lstm_cells=32, components=5, conv_channels=(4, 8, 8, 16), pose_input=True)
    net = init_seeded(ArmPilotNet(cfg), 3)
    with tempfile.TemporaryDirectory() as tmp:
        ckpt = os.path.join(tmp, "fixture.pt")
        torch.save({"model": net.state_dict(), "config": asdict(cfg)}, ckpt)
        export_bundle(OUT, seed=3, checkpoint=ckpt, name="pose-fixture", version="0.1.0",
                      description="seeded untrained weights with a pose feature block; test fixture")


if __name__ == "__main__":
    main()
