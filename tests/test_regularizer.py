import math

import torch

from rdr.learning.nets import ActorEnsemble
from rdr.learning.regularizer import distinguishability, diversity_metrics


def test_value_on_a_hand_computed_example():
    # 3 actors, 2 states, 2 features.
    phi = torch.tensor([[[1.0, 0.0], [2.0, 1.0]],
                        [[0.0, 3.0], [1.0, 1.0]],
                        [[2.0, 2.0], [0.0, 1.0]]])
    # <phi_0, phi_1> per state: (0, 3) -> mean 1.5; <phi_0, phi_2>: (2, 1) -> 1.5; <phi_1, phi_2>: (6, 1) -> 3.5
    expected = torch.tensor([1.5 + 1.5, 1.5 + 3.5, 1.5 + 3.5])
    torch.testing.assert_close(distinguishability(phi), expected)


def test_gradient_wrt_own_phi_is_mean_of_the_others():
    torch.manual_seed(0)
    n, b, d = 4, 5, 3
    phi = torch.rand(n, b, d, requires_grad=True)
    for i in range(n):
        (grad,) = torch.autograd.grad(distinguishability(phi)[i], phi)
        expected = torch.zeros(n, b, d)
        expected[i] = (phi.detach().sum(0) - phi.detach()[i]) / b
        torch.testing.assert_close(grad, expected)  # zero for every k != i: the stop-gradient


def test_no_gradient_from_l_i_reaches_another_actors_parameters():
    torch.manual_seed(1)
    actors = ActorEnsemble(3, 4, 2, [8, 8], torch.ones(2))
    _, phi = actors(torch.randn(6, 4))
    distinguishability(phi)[1].backward()
    assert actors.net.head.weight.grad is None  # phi is the decision module's input
    for param in actors.net.hidden.parameters():
        assert param.grad[1].abs().sum() > 0
        assert param.grad[0].abs().sum() == 0 and param.grad[2].abs().sum() == 0


def test_per_actor_batches_use_actor_is_states_for_every_partner():
    torch.manual_seed(2)
    n, b, d = 3, 4, 5
    cross = torch.rand(n, n, b, d)  # cross[k, i] = actor k on actor i's batch
    phi = cross[torch.arange(n), torch.arange(n)].clone().requires_grad_(True)
    others = cross.sum(0) - cross[torch.arange(n), torch.arange(n)]  # [i] = sum over k != i of cross[k, i]
    got = distinguishability(phi, others)
    for i in range(n):
        want = sum((cross[i, i] * cross[k, i]).sum(-1).mean() for k in range(n) if k != i)
        torch.testing.assert_close(got[i], want)


def test_diversity_metrics_by_hand():
    phi = torch.tensor([[[1.0, 0.0]], [[1.0, 1.0]]])  # 2 actors, 1 state
    actions = torch.tensor([[[0.0, 0.0]], [[3.0, 4.0]]])
    m = diversity_metrics(actions, phi)
    assert m["phi_inner"] == 1.0
    assert math.isclose(m["phi_cosine"], 1 / math.sqrt(2), rel_tol=1e-6)
    assert m["action_distance"] == 5.0
    assert m["dead_frac_0"] == 0.5 and m["dead_frac_1"] == 0.0 and m["dead_frac"] == 0.25
    single = diversity_metrics(actions[:1], phi[:1])
    assert math.isnan(single["phi_inner"]) and math.isnan(single["action_distance"])
