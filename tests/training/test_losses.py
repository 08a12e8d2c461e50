"""InfoNCE against values computed by hand."""

from __future__ import annotations

import math

import pytest
import torch

from schemas.training import LossConfig
from training.losses import (
    ContrastiveLoss,
    dense_info_nce,
    info_nce,
    local_gap_spread,
    pasted_tactile_hinge,
    squared_modality_gap,
)

# unit rows: V = identity, T = [[1, 0], [0.6, 0.8]] -> V T^T = [[1, 0.6], [0, 0.8]]
V = torch.tensor([[1.0, 0.0], [0.0, 1.0]])
T = torch.tensor([[1.0, 0.0], [0.6, 0.8]])


def ce(logits_row: list[float], target: int) -> float:
    return -logits_row[target] + math.log(sum(math.exp(x) for x in logits_row))


def test_one_sided_is_the_papers_cross_entropy_against_the_diagonal() -> None:
    expected = (ce([1.0, 0.6], 0) + ce([0.0, 0.8], 1)) / 2
    assert info_nce(V, T, 1.0, symmetric=False).item() == pytest.approx(expected, abs=1e-6)


def test_symmetric_averages_both_directions() -> None:
    rows = (ce([1.0, 0.6], 0) + ce([0.0, 0.8], 1)) / 2
    cols = (ce([1.0, 0.0], 0) + ce([0.6, 0.8], 1)) / 2  # rows of (V T^T)^T
    assert rows != pytest.approx(cols)  # the example tells the two variants apart
    assert info_nce(V, T, 1.0, symmetric=True).item() == pytest.approx((rows + cols) / 2, 1e-6)


def test_scale_multiplies_the_logits() -> None:
    s = math.e
    expected = (ce([s * 1.0, s * 0.6], 0) + ce([0.0, s * 0.8], 1)) / 2
    assert info_nce(V, T, s, symmetric=False).item() == pytest.approx(expected, abs=1e-6)


def test_identical_pairs_with_orthogonal_rows() -> None:
    # each row: -log(e / (e + 1)) = log(1 + 1/e)
    loss = info_nce(V, V, 1.0, symmetric=True)
    assert loss.item() == pytest.approx(math.log(1 + math.exp(-1)), abs=1e-6)


def test_default_config_is_symmetric_with_a_learnable_scale_from_1_over_007() -> None:
    loss = ContrastiveLoss(LossConfig())
    assert loss.symmetric
    assert loss.scale().item() == pytest.approx(1 / 0.07, rel=1e-6)
    assert [p.requires_grad for p in loss.parameters()] == [True]
    assert loss(V, T).item() == pytest.approx(info_nce(V, T, 1 / 0.07, True).item(), abs=1e-5)


def test_the_codes_fixed_scale_e_is_a_config_away() -> None:
    loss = ContrastiveLoss(LossConfig(learnable_temperature=False, temperature=1 / math.e))
    assert loss.scale().item() == pytest.approx(math.e, rel=1e-6)
    assert not any(p.requires_grad for p in loss.parameters())
    assert loss(V, T).item() == pytest.approx(info_nce(V, T, math.e, True).item(), abs=1e-6)


def test_learnable_temperature_gets_a_gradient_and_is_clamped() -> None:
    loss = ContrastiveLoss(LossConfig(learnable_temperature=True, temperature=0.5, max_scale=4))
    (parameter,) = list(loss.parameters())
    assert loss.scale().item() == pytest.approx(2.0)
    loss(V, T).backward()
    assert parameter.grad is not None and parameter.grad.abs().item() > 0
    with torch.no_grad():
        parameter.fill_(math.log(1000.0))
    assert loss.scale().item() == pytest.approx(4.0)


def test_the_tactile_self_term_adds_its_weighted_symmetric_infonce() -> None:
    t2 = torch.tensor([[0.8, 0.6], [0.0, 1.0]])
    s = 1 / 0.07
    plain = info_nce(V, T, s, True).item()
    loss = ContrastiveLoss(LossConfig(tactile_self_weight=0.5))
    expected = plain + 0.5 * info_nce(T, t2, s, True).item()
    assert loss(V, T, t2).item() == pytest.approx(expected, abs=1e-5)
    assert loss(V, T).item() == pytest.approx(plain, abs=1e-5)  # no second views, no term
    assert ContrastiveLoss(LossConfig())(V, T, t2).item() == pytest.approx(plain, abs=1e-5)


def test_the_vision_self_term_adds_its_own_weighted_infonce_beside_the_tactile_one() -> None:
    t2, v2 = torch.tensor([[0.8, 0.6], [0.0, 1.0]]), torch.tensor([[0.6, 0.8], [1.0, 0.0]])
    s = 1 / 0.07
    plain = info_nce(V, T, s, True).item()
    loss = ContrastiveLoss(LossConfig(tactile_self_weight=0.5, vision_self_weight=2.0))
    expected = plain + 0.5 * info_nce(T, t2, s, True).item() + 2.0 * info_nce(V, v2, s, True).item()
    assert loss(V, T, t2, vision_2=v2).item() == pytest.approx(expected, abs=1e-5)
    only_vision = plain + 2.0 * info_nce(V, v2, s, True).item()
    assert loss(V, T, vision_2=v2).item() == pytest.approx(only_vision, abs=1e-5)
    vision_only = ContrastiveLoss(LossConfig(vision_self_weight=2.0))
    assert vision_only(V, T, t2).item() == pytest.approx(plain, abs=1e-5)  # no tactile term


def test_each_modality_s_own_head_serves_its_own_term() -> None:
    torch.manual_seed(0)
    g1, g2 = torch.randn(4, 6), torch.randn(4, 6)
    config = LossConfig(
        tactile_self_weight=1.0, tactile_self_head=5, vision_self_weight=1.0, vision_self_head=3
    )
    loss = ContrastiveLoss(config, 6, 6)
    assert loss.self_head is not None and loss.vision_self_head is not None
    s = 1 / 0.07
    vision_head = loss.vision_self_head
    projected = [torch.nn.functional.normalize(vision_head(g), dim=-1) for g in (g1, g2)]
    assert projected[0].shape == (4, 3)
    expected = info_nce(V, T, s, True) + info_nce(projected[0], projected[1], s, True)
    value = loss(V, T, vision_features=(g1, g2))
    assert value.item() == pytest.approx(expected.item(), abs=1e-5)
    value.backward()
    assert all(p.grad is not None for p in vision_head.parameters())
    assert all(p.grad is None for p in loss.self_head.parameters())  # the tactile head: unused
    # the tactile head's state keys are the ones it always had, the camera's beside them
    keys = set(loss.state_dict())
    assert "self_head.0.weight" in keys and "vision_self_head.0.weight" in keys


def test_the_self_term_on_its_own_head_projects_the_pooled_features_first() -> None:
    torch.manual_seed(0)
    f1, f2 = torch.randn(4, 6), torch.randn(4, 6)
    loss = ContrastiveLoss(LossConfig(tactile_self_weight=2.0, tactile_self_head=5), 6)
    assert loss.self_head is not None
    s = 1 / 0.07
    head = loss.self_head
    projected = [torch.nn.functional.normalize(head(f), dim=-1) for f in (f1, f2)]
    expected = info_nce(V, T, s, True) + 2.0 * info_nce(projected[0], projected[1], s, True)
    value = loss(V, T, features=(f1, f2))
    assert value.item() == pytest.approx(expected.item(), abs=1e-5)
    # the term reads the features, not second embeddings, and is absent without them
    assert loss(V, T, T).item() == pytest.approx(info_nce(V, T, s, True).item(), abs=1e-5)
    value.backward()
    assert all(p.grad is not None and float(p.grad.abs().max()) > 0 for p in head.parameters())


def test_a_self_head_needs_its_term_and_the_trunk_s_width() -> None:
    with pytest.raises(ValueError, match="tactile_self_weight"):
        LossConfig(tactile_self_head=16)
    with pytest.raises(ValueError, match="feature width"):
        ContrastiveLoss(LossConfig(tactile_self_weight=1.0, tactile_self_head=16))
    assert ContrastiveLoss(LossConfig(tactile_self_weight=1.0), 6).self_head is None
    with pytest.raises(ValueError, match="vision_self_weight"):
        LossConfig(vision_self_head=16)
    with pytest.raises(ValueError, match="vision trunk's feature width"):
        ContrastiveLoss(LossConfig(vision_self_weight=1.0, vision_self_head=16), 6)


def test_the_queued_term_scores_each_query_against_keys_and_queue_by_hand() -> None:
    from training.losses import queued_info_nce

    bank_t = torch.tensor([[0.0, 1.0]])  # one queued tactile key
    bank_v = torch.tensor([[1.0, 0.0]])
    # with the live embeddings as keys and empty queues it is the batch's own InfoNCE
    empty = torch.zeros(0, 2)
    for symmetric in (False, True):
        plain = info_nce(V, T, 1.0, symmetric).item()
        alone = queued_info_nce((V, T), (V, T), (empty, empty), 1.0, symmetric).item()
        assert alone == pytest.approx(plain, abs=1e-6)
    # a queued key is one more candidate for every query of the other modality
    v2t = (ce([1.0, 0.6, 0.0], 0) + ce([0.0, 0.8, 1.0], 1)) / 2  # rows of V [T; bank_t]^T
    t2v = (ce([1.0, 0.0, 1.0], 0) + ce([0.6, 0.8, 0.6], 1)) / 2  # rows of T [V; bank_v]^T
    one = queued_info_nce((V, T), (V, T), (bank_v, bank_t), 1.0, symmetric=False)
    both = queued_info_nce((V, T), (V, T), (bank_v, bank_t), 1.0, symmetric=True)
    assert one.item() == pytest.approx(v2t, abs=1e-6)
    assert both.item() == pytest.approx((v2t + t2v) / 2, abs=1e-6)


def test_the_loss_takes_the_queued_term_in_place_of_the_live_one() -> None:
    loss = ContrastiveLoss(LossConfig(learnable_temperature=False, temperature=1.0))
    keys = (V, torch.tensor([[0.0, 1.0], [1.0, 0.0]]))  # the momentum copies disagree
    queues = (torch.zeros(0, 2), torch.zeros(0, 2))
    live = loss(V, T).item()
    queued = loss(V, T, queued=(keys, queues)).item()
    from training.losses import queued_info_nce

    assert queued == pytest.approx(queued_info_nce((V, T), keys, queues, 1.0, True).item())
    assert queued != pytest.approx(live)


# three pairs: pair 2 is pair 0 with a disc pasted in, and with T = V, V T^T = [[1, 0, 0.6],
# [0, 1, 0.8], [0.6, 0.8, 1]]; the margin raises (2, 0) and (0, 2), pair 0's and its copy's
PASTED_V = torch.tensor([[1.0, 0.0], [0.0, 1.0], [0.6, 0.8]])
PASTED = torch.tensor([[2, 0]])


def test_the_margin_raises_each_pasted_pairs_logits_against_its_recipient_by_hand() -> None:
    m, s = 0.3, 2.0
    # the margin is symmetric in (2, 0) and (0, 2), so rows and columns of V V^T agree
    rows = [[1.0, 0.0, 0.6 + m], [0.0, 1.0, 0.8], [0.6 + m, 0.8, 1.0]]
    expected = sum(ce([s * x for x in row], k) for k, row in enumerate(rows)) / 3
    hard = (PASTED, m)
    for symmetric in (False, True):
        got = info_nce(PASTED_V, PASTED_V, s, symmetric, hard).item()
        assert got == pytest.approx(expected, abs=1e-5)
    plain = info_nce(PASTED_V, PASTED_V, s, True).item()
    assert plain < expected
    assert info_nce(PASTED_V, PASTED_V, s, True, (PASTED, 0.0)).item() == pytest.approx(plain)
    empty = (torch.zeros(0, 2, dtype=torch.int64), m)
    assert info_nce(PASTED_V, PASTED_V, s, True, empty).item() == pytest.approx(plain)


def test_the_margin_pushes_a_pasted_pair_from_its_recipient_and_not_from_the_others() -> None:
    vision = PASTED_V.clone().requires_grad_(True)
    tactile = PASTED_V.clone()
    loss = ContrastiveLoss(
        LossConfig(learnable_temperature=False, temperature=0.5, paste_share=0.5, paste_margin=0.3)
    )
    plain = ContrastiveLoss(LossConfig(learnable_temperature=False, temperature=0.5))
    (grad,) = torch.autograd.grad(loss(vision, tactile, pasted=PASTED), vision)
    (plain_grad,) = torch.autograd.grad(plain(vision, tactile), vision)
    # descent moves the pasted vision view away from its recipient's tactile view, harder
    # with the margin; pair 1, which meets neither, feels the same pull from the others
    away = -grad[2] @ tactile[0]
    assert away < 0 and away < -plain_grad[2] @ tactile[0]
    assert loss(PASTED_V, tactile).item() == pytest.approx(plain(PASTED_V, tactile).item())


def test_the_queued_term_takes_the_margin_on_the_batch_s_keys() -> None:
    from training.losses import queued_info_nce

    bank = torch.tensor([[0.0, 1.0]])
    hard = (PASTED, 0.3)
    queues = (bank, bank)
    keys = (PASTED_V, PASTED_V)
    with_queue = queued_info_nce(keys, keys, queues, 2.0, True, hard).item()
    rows = [[1.0, 0.0, 0.9, 0.0], [0.0, 1.0, 0.8, 1.0], [0.9, 0.8, 1.0, 0.8]]
    expected = sum(ce([2.0 * x for x in row], k) for k, row in enumerate(rows)) / 3
    assert with_queue == pytest.approx(expected, abs=1e-5)


def test_the_tactile_hinge_is_each_pasted_views_cosine_to_its_recipient_above_the_ceiling() -> None:
    # pair 2 against pair 0: cosine 0.6; pair 1 against pair 0: cosine 0
    rows = torch.tensor([[2, 0], [1, 0]])
    assert pasted_tactile_hinge(PASTED_V, rows, 0.25).item() == pytest.approx(0.35 / 2)
    assert pasted_tactile_hinge(PASTED_V, rows, -0.5).item() == pytest.approx((1.1 + 0.5) / 2)
    assert pasted_tactile_hinge(PASTED_V, rows, 0.7).item() == 0.0
    assert pasted_tactile_hinge(PASTED_V, torch.zeros(0, 2, dtype=torch.int64), 0.0).item() == 0


def test_the_tactile_term_pushes_a_pasted_touch_from_its_recipients_and_spares_the_camera() -> None:
    vision = PASTED_V.clone().requires_grad_(True)
    tactile = PASTED_V.clone().requires_grad_(True)
    plain_config = LossConfig(learnable_temperature=False, temperature=0.5, paste_share=0.5)
    touch = ContrastiveLoss(plain_config.model_copy(update={"paste_tactile_weight": 2.0}))
    plain = ContrastiveLoss(plain_config)
    difference = touch(vision, tactile, pasted=PASTED) - plain(vision, tactile, pasted=PASTED)
    assert difference.item() == pytest.approx(2.0 * 0.6)  # the ceiling defaults to 0
    grad_v, grad_t = torch.autograd.grad(difference, (vision, tactile))
    # descent lowers the pasted touch's cosine to its recipient's, and leaves the camera alone
    assert -grad_t[2] @ tactile[0] < 0 and -grad_t[0] @ tactile[2] < 0
    assert grad_v.abs().max() == 0 and grad_t[1].abs().max() == 0
    assert touch(PASTED_V, PASTED_V).item() == pytest.approx(plain(PASTED_V, PASTED_V).item())


IDENTITY = torch.tensor([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def _geometry(on_gel: torch.Tensor, seen: torch.Tensor, batch: int) -> torch.Tensor:
    return torch.stack([on_gel, seen]).expand(batch, 2, 2, 3).contiguous()


def test_the_dense_term_pairs_each_tactile_cell_with_the_vision_cell_the_geometry_names() -> None:
    gen = torch.Generator().manual_seed(0)
    tactile = torch.randn(4, 8, 6, 6, generator=gen)
    # the vision map is the tactile map turned a quarter: out[i][j] = in[j][5 - i], so the
    # tactile point (x, y) is the vision point (y, -x)
    vision = torch.rot90(tactile, 1, dims=(2, 3))
    quarter = torch.tensor([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    turned = dense_info_nce(vision, tactile, _geometry(IDENTITY, quarter, 4), 8, 10.0, gen)
    ignored = dense_info_nce(vision, tactile, _geometry(IDENTITY, IDENTITY, 4), 8, 10.0, gen)
    assert turned.item() < 0.5 < ignored.item()


def test_the_dense_term_draws_only_cells_on_the_gel_that_the_vision_view_shows() -> None:
    gen = torch.Generator().manual_seed(1)
    vision, tactile = torch.randn(2, 3, 8, 6, 6, generator=gen)
    # on the gel: y' = 1.5 y + 0.5, so the rows at y = 1/2 and 5/6 (4 and 5) fall off it;
    # in view: x' = x + 0.4, so the column at x = 5/6 (5) falls beyond the vision view
    on_gel = torch.tensor([[1.0, 0.0, 0.0], [0.0, 1.5, 0.5]])
    seen = torch.tensor([[1.0, 0.0, 0.4], [0.0, 1.0, 0.0]])
    geometry = _geometry(on_gel, seen, 3)

    def term(tactile_map: torch.Tensor) -> float:
        drawn = torch.Generator().manual_seed(2)  # every usable cell is drawn, in one order
        return dense_info_nce(vision, tactile_map, geometry, 36, 10.0, drawn).item()

    base = term(tactile)
    unusable = tactile.clone()
    unusable[:, :, 4:] = torch.randn(3, 8, 2, 6, generator=gen)
    unusable[:, :, :, 5] = torch.randn(3, 8, 6, generator=gen)
    assert term(unusable) == pytest.approx(base, abs=1e-6)
    usable = tactile.clone()
    usable[:, :, 1, 1] = torch.randn(3, 8, generator=gen)
    assert term(usable) != pytest.approx(base, abs=1e-4)


def test_the_dense_term_is_zero_and_differentiable_without_a_usable_cell() -> None:
    tactile = torch.randn(2, 8, 6, 6, requires_grad=True)
    off = torch.tensor([[1.0, 0.0, 5.0], [0.0, 1.0, 0.0]])  # the whole view beside the gel
    loss = dense_info_nce(torch.randn(2, 8, 6, 6), tactile, _geometry(off, IDENTITY, 2), 8, 5.0)
    assert loss.item() == 0.0
    (grad,) = torch.autograd.grad(loss, tactile)
    assert float(grad.abs().max()) == 0.0


def test_the_contrastive_loss_adds_the_dense_term_on_heads_of_its_own() -> None:
    config = LossConfig(dense_weight=0.5, dense_head=4, dense_cells=4)
    with pytest.raises(ValueError, match="feature widths"):
        ContrastiveLoss(config)
    loss = ContrastiveLoss(config, tactile_features=6, vision_features=5)
    assert loss.dense_heads is not None
    last = list(loss.dense_heads["tactile"].children())[-1]
    assert isinstance(last, torch.nn.Conv2d) and last.out_channels == 4
    v, t = torch.nn.functional.normalize(torch.randn(2, 3, 8), dim=-1)
    maps = (torch.randn(3, 5, 6, 6), torch.randn(3, 6, 6, 6, requires_grad=True))
    dense = (*maps, _geometry(IDENTITY, IDENTITY, 3))
    with_term, without = loss(v, t, dense=dense), loss(v, t)
    assert with_term.item() > without.item() > 0
    (grad,) = torch.autograd.grad(with_term, maps[1])
    assert float(grad.abs().max()) > 0
    assert ContrastiveLoss(LossConfig(), 6, 5).dense_heads is None


def test_the_gap_term_adds_the_squared_distance_between_the_modalities_means() -> None:
    # mean V = (0.5, 0.5), mean T = (0.8, 0.4): the gap is (-0.3, 0.1), its square 0.1
    assert squared_modality_gap(V, T).item() == pytest.approx(0.1, abs=1e-6)
    plain = ContrastiveLoss(LossConfig(learnable_temperature=False, temperature=0.5))(V, T)
    gapped = LossConfig(learnable_temperature=False, temperature=0.5, gap_weight=2.0)
    with_gap = ContrastiveLoss(gapped)(V, T).item()
    assert with_gap == pytest.approx(plain.item() + 0.2, abs=1e-6)


def test_the_gap_term_pulls_the_two_clouds_together_and_leaves_matched_clouds_alone() -> None:
    loss = ContrastiveLoss(LossConfig(learnable_temperature=False, temperature=0.5, gap_weight=1.0))
    plain = ContrastiveLoss(LossConfig(learnable_temperature=False, temperature=0.5))
    tactile = T.clone().requires_grad_(True)
    (grad,) = torch.autograd.grad(loss(V, tactile), tactile)
    (plain_grad,) = torch.autograd.grad(plain(V, tactile), tactile)
    # the term's own gradient is 2 (mean T - mean V) / B on every row: descent moves T's mean
    # towards V's
    extra = grad - plain_grad
    assert torch.allclose(extra, torch.tensor([[0.3, -0.1], [0.3, -0.1]]), atol=1e-6)
    same = V.clone().requires_grad_(True)
    (grad,) = torch.autograd.grad(loss(V, same), same)
    (plain_grad,) = torch.autograd.grad(plain(V, same), same)
    assert torch.allclose(grad, plain_grad)


# two pairs of pairs far apart (rows 0, 1 along x, rows 2, 3 along y), each pair of pairs with a
# gap of its own along z: +0.2 and -0.2, so the batch's gap is 0 and every local one 0.2 from it
GROUPS_V = torch.tensor([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 1.0, 0.0]])
OWN_GAPS = torch.tensor([[0.0, 0.0, 0.2], [0.0, 0.0, 0.2], [0.0, 0.0, -0.2], [0.0, 0.0, -0.2]])


def test_the_local_gap_spread_is_each_neighbourhood_s_offset_against_the_batch_s() -> None:
    assert local_gap_spread(GROUPS_V, GROUPS_V - OWN_GAPS, 2).item() == pytest.approx(0.04)
    # one offset shared by every pair, however large, is the global gap's business, not this
    shared = GROUPS_V - torch.tensor([0.0, 0.0, 0.5])
    assert local_gap_spread(GROUPS_V, shared, 2).item() == pytest.approx(0.0, abs=1e-9)
    # a neighbourhood of the whole batch is the batch: nothing local is left
    assert local_gap_spread(GROUPS_V, GROUPS_V - OWN_GAPS, 4).item() == pytest.approx(0.0, abs=1e-9)


def test_the_local_gap_term_moves_each_group_s_offset_towards_the_batch_s() -> None:
    plain = ContrastiveLoss(LossConfig(learnable_temperature=False, temperature=0.5))
    local = ContrastiveLoss(
        LossConfig(
            learnable_temperature=False,
            temperature=0.5,
            local_gap_weight=2.0,
            local_gap_neighbours=2,
        )
    )
    tactile = (GROUPS_V - OWN_GAPS).requires_grad_(True)
    with_term, without = local(GROUPS_V, tactile), plain(GROUPS_V, tactile)
    assert with_term.item() == pytest.approx(without.item() + 2.0 * 0.04, abs=1e-6)
    (grad,) = torch.autograd.grad(with_term, tactile)
    (plain_grad,) = torch.autograd.grad(without, tactile)
    extra = grad - plain_grad
    # d/dT of mean_i |local_i - 0|^2 with local_i = mean over its group of (V - T): -2 local / B
    # on each row, times the weight; descent raises the first group's T along z, lowers the second's
    expected = -2.0 * 2.0 * OWN_GAPS / 4
    assert torch.allclose(extra, expected, atol=1e-6)


def test_the_local_gap_spread_of_a_large_set_is_the_same_by_blocks() -> None:
    # validation scores every held-out pair at once; more than one block of 1024 rows
    generator = torch.Generator().manual_seed(0)
    vision = torch.nn.functional.normalize(torch.randn(1500, 8, generator=generator), dim=-1)
    tactile = torch.nn.functional.normalize(
        vision + 0.5 * torch.randn(1500, 8, generator=generator), dim=-1
    )
    where = torch.nn.functional.normalize(vision + tactile, dim=-1)
    near = (where @ where.T).topk(8, dim=1).indices
    gap = vision - tactile
    whole = (gap[near].mean(1) - gap.mean(0)).pow(2).sum(-1).mean()
    assert local_gap_spread(vision, tactile, 8).item() == pytest.approx(whole.item(), rel=1e-6)


def test_the_local_gap_spread_of_a_large_set_builds_no_square_matrix() -> None:
    # 3000 held-out pairs: a 3000 x 3000 float32 matrix is 36 MB, one block of rows 12 MB
    generator = torch.Generator().manual_seed(0)
    vision = torch.randn(3000, 8, generator=generator)
    tactile = torch.randn(3000, 8, generator=generator)
    with torch.profiler.profile(profile_memory=True) as profile, torch.no_grad():
        local_gap_spread(vision, tactile, 8)
    largest = max(event.cpu_memory_usage for event in profile.events())
    assert 0 < largest < 3000 * 3000 * 4


def test_the_local_gap_spread_s_gradient_is_the_same_run_to_run_at_two_threads() -> None:
    """Indexing the gaps by their neighbours (gap[near]) accumulated its gradient in an order
    that varied run to run at two threads, so no two CPU trainings agreed past a few steps."""
    generator = torch.Generator().manual_seed(0)
    vision_start = torch.randn(384, 32, generator=generator)
    tactile_start = torch.randn(384, 32, generator=generator)
    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        grads = []
        for _ in range(5):
            vision = vision_start.clone().requires_grad_(True)
            tactile = tactile_start.clone().requires_grad_(True)
            local_gap_spread(vision, tactile, 8).backward()  # type: ignore[no-untyped-call]
            assert vision.grad is not None and tactile.grad is not None
            grads.append(torch.cat([vision.grad, tactile.grad]))
    finally:
        torch.set_num_threads(threads)
    assert all(torch.equal(grads[0], g) for g in grads[1:])
