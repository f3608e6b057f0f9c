"""VINN + chunking: BYOL learns, retrieval gives a demonstrated step its own chunk, k selection and the state
weight on constructed examples, and the index through cotrain.py's pipeline and checkpoint."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from vinn import VINN, byol_loss, chunk_targets, make_config, random_views


def tiny(**overrides) -> VINN:
    torch.manual_seed(0)
    return VINN(make_config("tiny", n_cameras=1, **overrides))


def test_byol_loss_is_two_minus_twice_the_cosine_and_falls_on_a_tiny_set():
    a, b = torch.tensor([[1.0, 0.0]]), torch.tensor([[0.0, 2.0]])
    assert float(byol_loss(a, a * 3)) == pytest.approx(0.0, abs=1e-6)  # the same direction: 0
    assert float(byol_loss(a, b)) == pytest.approx(2.0)                 # orthogonal: 2
    assert float(byol_loss(a, -a)) == pytest.approx(4.0)                # opposite: 4

    model = tiny()
    g = torch.Generator().manual_seed(0)
    images = torch.rand(8, 1, 3, 24, 32, generator=g)
    images[:, :, :, 8:16] *= torch.linspace(0, 1, 8).view(8, 1, 1, 1, 1)  # each image its own band
    views = random_views(images[:, 0], torch.Generator().manual_seed(1))
    assert views.shape == images[:, 0].shape and 0 <= views.min() and views.max() <= 1
    assert not torch.allclose(views, images[:, 0])
    optimizer = torch.optim.AdamW(model.param_groups())
    losses = []
    for _ in range(60):
        loss = model.loss({"images": images})["loss"]
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        model.after_step()
        losses.append(float(loss.detach()))
    assert np.mean(losses[-10:]) < 0.6 * np.mean(losses[:5]), losses
    # the target moved towards the online encoder, but is not it (momentum 0.9)
    online, target = model.encoders[0].backbone.conv1.weight, model.target_encoders[0].backbone.conv1.weight
    assert not torch.equal(online, target) and not target.requires_grad


def index_three_episodes(model: VINN):
    """Three episodes of random images; returns their features, qpos, actions and lengths."""
    g = torch.Generator().manual_seed(3)
    lengths = [5, 7, 4]
    images = torch.rand(sum(lengths), 1, 3, 24, 32, generator=g)
    qpos = torch.randn(sum(lengths), 14, generator=g)
    actions = torch.randn(sum(lengths), 16, generator=g)
    model.set_index(model.features(images), qpos, actions, lengths)
    return images, qpos, actions, lengths


def test_a_demonstrated_step_retrieves_its_own_chunk():
    model = tiny()
    model.eval()
    images, qpos, actions, lengths = index_three_episodes(model)
    model.cfg = replace(model.cfg, k=1)
    assert model.cfg.index_size == 16
    start = lengths[0]  # the second episode's steps 0 and 5 (of 7)
    for row, step in ((start, 0), (start + 5, 5)):
        chunk = model.predict(images[row:row + 1], qpos[row:row + 1])[0]
        expected = chunk_targets(actions[start:start + 7].numpy(), model.cfg.chunk_size)[step]
        np.testing.assert_allclose(chunk.numpy(), expected, atol=1e-5)  # its episode's next actions, the last repeated
    # a reloaded checkpoint holds the index and k
    copy = VINN(model.cfg)
    copy.load_state_dict(model.state_dict())
    copy.eval()
    torch.testing.assert_close(copy.predict(images[3:4], qpos[3:4]), model.predict(images[3:4], qpos[3:4]))
    with pytest.raises(ValueError, match="no retrieval index"):
        tiny().predict(images[:1], qpos[:1])


def test_k_selection_picks_the_k_whose_blend_is_nearest_on_held_out_steps():
    model = tiny(chunk_size=1, state_weight=0.0)
    # index rows on a line at 0, 1, 2, 10, 11 with actions 0, 3, 0, 100, 100 (one episode; chunk 1: its action)
    features = torch.tensor([[0.0], [1.0], [2.0], [10.0], [11.0]])
    actions = torch.zeros(5, 16)
    actions[:, 0] = torch.tensor([0.0, 3.0, 0.0, 100.0, 100.0])
    model.set_index(features, torch.zeros(5, 14), actions, [5])
    # a query at 1: k = 1 gives 3; k = 3 gives 3 / (1 + 2 e^-1) = 1.7284; k = 4 adds 100 e^-9 / ... > 0
    target = torch.zeros(1, 1, 16)
    target[0, 0, 0] = 3 / (1 + 2 * np.exp(-1))
    errors = model.select_k(torch.tensor([[1.0]]), torch.zeros(1, 14), target)
    assert model.cfg.k == 3 and errors[3] < 1e-6 < errors[4] < errors[1]
    assert sorted(errors) == list(range(1, 6))  # max_k 20, capped by the 5 rows


def test_the_state_weight_decides_between_what_looks_alike_and_what_is_posed_alike():
    model = tiny(chunk_size=1, state_weight=0.0)
    # row A looks nearer (feature distance 0.5) but is posed 1 away; row B looks farther (1.0), posed the same
    features = torch.tensor([[0.5], [1.0]])
    qpos = torch.zeros(2, 14)
    qpos[0, 0] = 1.0
    actions = torch.tensor([[1.0] * 16, [2.0] * 16])
    model.set_index(features, qpos, actions, [1, 1])
    query = (torch.zeros(1, 1), torch.zeros(1, 14))
    assert float(model.blend(model.distances(*query), 1)[0, 0, 0]) == 1.0  # images alone: A
    model.cfg = replace(model.cfg, state_weight=5.0)
    assert float(model.blend(model.distances(*query), 1)[0, 0, 0]) == 2.0  # 0.5 + 5 x 1 against 1.0: B


def test_bad_configs_are_refused():
    with pytest.raises(ValueError, match="camera_weights has 2 entries for 3 cameras"):
        make_config("tiny", camera_weights=(1.0, 1.0))
    with pytest.raises(ValueError, match="always use group norm"):
        make_config("tiny", backbone_norm="frozen_bn")
    with pytest.raises(ValueError, match="episodes of 3 steps"):
        tiny().set_index(torch.zeros(4, 512), torch.zeros(4, 14), torch.zeros(4, 16), [3])
    p = make_config("paper")
    assert (p.chunk_size, p.state_weight, p.lr, p.batch_size, p.weight_decay) == (100, 5.0, 3e-4, 128, 1.5e-6)
