import torch
from torch import nn

from rdr.learning.nets import ActorEnsemble, CriticEnsemble, EnsembleMLP, off_diagonal, soft_update


def plain_copies(ens: EnsembleMLP) -> list[nn.Sequential]:
    """N ordinary nn.Sequential MLPs holding the ensemble's weights."""
    nets = []
    for m in range(ens.n):
        layers = []
        for layer in [*ens.hidden, ens.head]:
            lin = nn.Linear(layer.weight.shape[1], layer.weight.shape[2])
            with torch.no_grad():
                lin.weight.copy_(layer.weight[m].T)
                lin.bias.copy_(layer.bias[m, 0])
            layers += [lin, nn.ReLU()]
        nets.append(nn.Sequential(*layers[:-1]))
    return nets


def test_ensemble_equals_separate_mlps_forward_and_gradients():
    torch.manual_seed(0)
    ens = EnsembleMLP(3, 5, [7, 6], 2)
    plain = plain_copies(ens)
    x = torch.randn(3, 4, 5)
    out, phi = ens(x)
    for m, net in enumerate(plain):
        torch.testing.assert_close(out[m], net(x[m]))
        torch.testing.assert_close(phi[m], net[:-1](x[m]))
    (out**2).sum().backward()
    for m, net in enumerate(plain):
        (net(x[m]) ** 2).sum().backward()
        for layer, lin in zip([*ens.hidden, ens.head], net[::2]):
            torch.testing.assert_close(layer.weight.grad[m], lin.weight.grad.T)
            torch.testing.assert_close(layer.bias.grad[m, 0], lin.bias.grad)


def test_shared_input_and_member_slice_match_full_evaluation():
    torch.manual_seed(1)
    ens = EnsembleMLP(4, 3, [8], 1)
    x = torch.randn(6, 3)
    shared, _ = ens(x)
    expanded, _ = ens(x.expand(4, 6, 3))
    torch.testing.assert_close(shared, expanded)
    sliced, _ = ens(x, slice(1, 3))
    torch.testing.assert_close(sliced, shared[1:3])


def test_actor_ensemble_phi_is_the_decision_layers_input():
    torch.manual_seed(2)
    actors = ActorEnsemble(2, 3, 2, [16, 16], torch.tensor([0.5, 2.0]))
    obs = torch.randn(5, 3)
    actions, phi = actors(obs)
    assert actions.shape == (2, 5, 2) and phi.shape == (2, 5, 16)
    assert (phi >= 0).all()
    head = actors.net.head
    rebuilt = torch.tensor([0.5, 2.0]) * torch.tanh(phi @ head.weight + head.bias)
    torch.testing.assert_close(actions, rebuilt)
    assert (actions.abs() <= torch.tensor([0.5, 2.0])).all()


def test_critic_ensemble_shape_and_soft_update():
    torch.manual_seed(3)
    critics = CriticEnsemble(2, 3, 2, [8])
    assert critics(torch.randn(4, 3), torch.randn(4, 2)).shape == (2, 4)
    target = CriticEnsemble(2, 3, 2, [8])
    before = [p.clone() for p in target.parameters()]
    soft_update(target, critics, 0.25)
    for b, t, o in zip(before, target.parameters(), critics.parameters()):
        torch.testing.assert_close(t, 0.75 * b + 0.25 * o)


def test_off_diagonal_evaluates_every_member_on_every_other_members_input():
    torch.manual_seed(4)
    n = 4
    critics = CriticEnsemble(n, 3, 2, [8])
    obs, act = torch.randn(n, 5, 3), torch.randn(n, 5, 2)
    results = off_diagonal(n, critics, obs, act)
    assert len(results) == n - 1
    for s, q in enumerate(results, start=1):
        for i in range(n):
            k = (i + s) % n  # member k on input row i
            want = critics(obs[i], act[i])[k]
            torch.testing.assert_close(q[i], want)
