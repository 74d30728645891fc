"""The cpu config overfits one real window of the CMU pair (the learning machinery works)."""
import pytest
import torch

from model_core.config import load_config
from model_core.model import ReMoS
from model_core.motion.bvh import CMU_UNIT_M, joint_positions_for, read_bvh
from model_core.motion.resample import resample
from model_core.normalization import Stats, to_model, window_frame
from model_core.skeleton import preset


@pytest.mark.slow
def test_cpu_config_overfits_one_real_window(cmu_pair_dir):
    skel = preset("cmu")
    a = resample(joint_positions_for(skel, read_bvh(cmu_pair_dir / "a.bvh"), CMU_UNIT_M)[1:], 120, 30)
    b = resample(joint_positions_for(skel, read_bvh(cmu_pair_dir / "b.bvh"), CMU_UNIT_M)[1:], 120, 30)
    n = 16
    actor, reactor = a[20:20 + n], b[20:20 + n]
    frame = window_frame(actor, skel)
    ab, ah = to_model(actor, frame, skel)
    rb, rh = to_model(reactor, frame, skel)
    batch = {k: torch.as_tensor(v)[None] for k, v in
             {"actor_body": ab, "actor_hands": ah, "reactor_body": rb, "reactor_hands": rh}.items()}
    torch.manual_seed(0)
    model = ReMoS.from_config(load_config("cpu"), skel, window=n)
    model.set_stats(Stats.fit(rb[None]), Stats.fit(rh[None]))
    fixed = torch.Generator().manual_seed(7)

    def eval_loss():
        model.eval()
        with torch.no_grad():
            g = torch.Generator().manual_seed(7)
            big = {k: v.repeat(16, 1, 1, 1) for k, v in batch.items()}
            loss, _ = model.stage_loss("body", big, generator=g)
        model.train()
        return float(loss)

    before = eval_loss()
    opt = torch.optim.Adam(model.body.parameters(), lr=2e-3)
    for _ in range(250):
        loss, _ = model.stage_loss("body", {k: v.repeat(4, 1, 1, 1) for k, v in batch.items()}, generator=fixed)
        opt.zero_grad()
        loss.backward()
        opt.step()
    after = eval_loss()
    assert after < before / 10, (before, after)
