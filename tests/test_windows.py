import torch

from dinowm_rl.data import FrameskipWindows, Normalizer, split_episodes


def test_windows_keep_every_frameskip_th_frame_and_group_actions_in_time_order():
    starts = torch.tensor([0, 20])  # two episodes of 20 frames
    w = FrameskipWindows(starts, 20, torch.tensor([0, 1]), history=3, frameskip=5)
    # last kept frame (start + 15) must stay inside the episode: 5 starts per episode
    assert len(w) == 10
    assert w.starts.tolist() == [0, 1, 2, 3, 4, 20, 21, 22, 23, 24]
    s = torch.tensor([2])
    assert w.frame_rows(s).tolist() == [[2, 7, 12, 17]]
    rows = w.action_rows(s)  # (1, H, f)
    assert rows.tolist() == [[[2, 3, 4, 5, 6], [7, 8, 9, 10, 11], [12, 13, 14, 15, 16]]]
    # a raw action table where action = (row, -row): the token is the fs actions concatenated
    actions = torch.stack([torch.arange(40.0), -torch.arange(40.0)], -1)
    token = actions[rows].flatten(-2)[0, 0]
    assert token.tolist() == [2, -2, 3, -3, 4, -4, 5, -5, 6, -6]


def test_windows_never_cross_episodes():
    starts = torch.arange(4) * 12
    w = FrameskipWindows(starts, 12, torch.arange(4), history=2, frameskip=3)
    rows = w.frame_rows(w.starts)
    assert ((rows // 12) == (rows[:, :1] // 12)).all()


def test_split_is_disjoint_deterministic_and_complete():
    a = split_episodes(50, 0.2, seed=3)
    b = split_episodes(50, 0.2, seed=3)
    assert all(torch.equal(x, y) for x, y in zip(a, b))
    train, val = a
    assert len(val) == 10 and not set(train.tolist()) & set(val.tolist())
    assert sorted(train.tolist() + val.tolist()) == list(range(50))
    assert not torch.equal(split_episodes(50, 0.2, seed=4)[1], val)


def test_normalizer_round_trip():
    x = torch.randn(100, 3) * 5 + 2
    n = Normalizer.fit(x)
    z = n.normalize(x)
    torch.testing.assert_close(z.mean(0), torch.zeros(3), atol=1e-5, rtol=0)
    torch.testing.assert_close(n.denormalize(z), x, atol=1e-4, rtol=0)
    torch.testing.assert_close(Normalizer.from_dict(n.to_dict()).std, n.std)
