"""PointNet++ kernels against brute-force NumPy oracles; module shapes and gradients."""

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from jaxav.perception import pointnet2 as P


def _cloud(seed: int, n: int = 200) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-2, 2, size=(n, 3)).astype(np.float32)


def _fps_oracle(points: np.ndarray, s: int, valid: np.ndarray) -> list[int]:
    chosen = [int(np.argmax(valid))]
    dist = np.where(valid, np.inf, -1.0)
    for _ in range(1, s):
        d = np.sum((points - points[chosen[-1]]) ** 2, -1)
        dist = np.where(valid, np.minimum(dist, d), -1.0)
        chosen.append(int(np.argmax(dist)))
    return chosen


def test_farthest_point_sample_against_numpy():
    pts = _cloud(0)
    idx, ok = jax.jit(P.farthest_point_sample, static_argnums=1)(pts, 32)
    assert idx[0] == 0 and np.all(ok)
    assert list(np.asarray(idx)) == _fps_oracle(pts, 32, np.ones(200, bool))
    assert len(set(np.asarray(idx).tolist())) == 32


def test_farthest_point_sample_breaks_ties_to_the_lower_index():
    grid = np.stack(np.meshgrid(*[np.arange(4.0)] * 3, indexing="ij"), -1).reshape(-1, 3).astype(np.float32)
    idx, _ = P.farthest_point_sample(jnp.asarray(grid), 20)  # integer distances: ties at every step
    assert list(np.asarray(idx)) == _fps_oracle(grid, 20, np.ones(len(grid), bool))


def test_farthest_point_sample_respects_the_valid_mask():
    pts = _cloud(1, 50)
    valid = np.zeros(50, bool)
    valid[[3, 7, 8, 20, 31, 40]] = True
    idx, ok = P.farthest_point_sample(jnp.asarray(pts), 10, jnp.asarray(valid))
    idx = np.asarray(idx)
    assert idx[0] == 3 and np.all(valid[idx])
    assert list(np.asarray(ok)) == [True] * 6 + [False] * 4
    assert sorted(idx[:6].tolist()) == [3, 7, 8, 20, 31, 40]
    assert list(idx) == _fps_oracle(pts, 10, valid)


def _ball_oracle(points, centers, radius, k, valid):
    idx = np.zeros((len(centers), k), int)
    count = np.zeros(len(centers), int)
    for s, c in enumerate(centers):
        hits = [n for n in range(len(points)) if valid[n] and np.sum((points[n] - c) ** 2) < radius**2][:k]
        count[s] = len(hits)
        if hits:
            idx[s] = hits + [hits[0]] * (k - len(hits))
    return idx, count


def test_ball_query_against_numpy():
    pts = _cloud(2)
    valid = np.random.default_rng(2).uniform(size=200) < 0.8
    centers = np.concatenate([pts[:20], [[10.0, 10.0, 10.0]]]).astype(np.float32)  # the last ball is empty
    for radius, k in [(0.5, 8), (1.0, 16), (0.2, 4)]:
        idx, count = P.ball_query(jnp.asarray(pts), jnp.asarray(centers), radius, k, jnp.asarray(valid))
        o_idx, o_count = _ball_oracle(pts.astype(np.float64), centers, radius, k, valid)
        np.testing.assert_array_equal(count, o_count)
        np.testing.assert_array_equal(idx, o_idx)
    assert count[-1] == 0 and np.all(np.asarray(idx)[-1] == 0)


def test_group_gives_relative_coordinates_and_zeroes_empty_balls():
    pts = _cloud(3, 64)
    feats = np.random.default_rng(3).normal(size=(64, 5)).astype(np.float32)
    centers = np.concatenate([pts[:4], [[9.0, 9.0, 9.0]]]).astype(np.float32)
    idx, count = P.ball_query(jnp.asarray(pts), jnp.asarray(centers), 1.0, 6)
    g = np.asarray(P.group(jnp.asarray(pts), jnp.asarray(feats), jnp.asarray(centers), idx, count))
    assert g.shape == (5, 6, 8)
    idx = np.asarray(idx)
    np.testing.assert_allclose(g[:4, :, :3], pts[idx[:4]] - centers[:4, None], atol=1e-6)
    np.testing.assert_allclose(g[:4, :, 3:], feats[idx[:4]])
    assert np.all(g[4] == 0)
    assert P.group(jnp.asarray(pts), None, jnp.asarray(centers), jnp.asarray(idx), count).shape == (5, 6, 3)


def test_three_nn_interpolation_against_numpy():
    rng = np.random.default_rng(4)
    pts, known = _cloud(4, 100), _cloud(5, 30)
    known_valid = rng.uniform(size=30) < 0.7
    feats = rng.normal(size=(30, 6)).astype(np.float32)
    out = np.asarray(P.interpolate(jnp.asarray(pts), jnp.asarray(known), jnp.asarray(feats), jnp.asarray(known_valid)))
    kv = np.flatnonzero(known_valid)
    d = np.sqrt(np.sum((pts[:, None].astype(np.float64) - known[kv][None]) ** 2, -1))  # [N, V]
    nn = np.argsort(d, 1)[:, :3]
    dn = np.take_along_axis(d, nn, 1)
    w = 1 / (dn + 1e-8)
    w /= w.sum(1, keepdims=True)
    oracle = np.einsum("nj,njc->nc", w, feats[kv][nn])
    np.testing.assert_allclose(out, oracle, rtol=1e-4, atol=1e-5)
    dist, idx, found = P.three_nn(jnp.asarray(pts), jnp.asarray(known), jnp.asarray(known_valid))
    np.testing.assert_array_equal(np.asarray(idx), kv[nn])
    np.testing.assert_allclose(dist, dn, rtol=1e-4, atol=1e-5)
    assert np.all(found)


def _three_nn_oracle(points: np.ndarray, known: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Indices and found flags of the three nearest valid known points by brute force,
    ties to the lower index (a stable sort of float32 squared distances computed as the
    kernel does, one coordinate at a time)."""
    d2 = sum((points[:, None, i] - known[None, :, i]) ** 2 for i in range(3))
    d2 = np.where(valid[None, :], d2, np.inf)
    order = np.argsort(d2, 1, kind="stable")[:, :3]
    found = np.isfinite(np.take_along_axis(d2, order, 1))
    return np.where(found, order, 0), found


def test_three_nn_in_groups_against_brute_force_with_ties_and_empty_groups():
    rng = np.random.default_rng(9)
    pts = rng.uniform(-5, 5, (300, 3)).astype(np.float32)
    known = rng.uniform(-5, 5, (1024, 3)).astype(np.float32)  # groups of 16 (64 groups)
    known[[700, 40, 3]] = known[500]  # exact ties across groups: the lower index comes first
    pts[:5] = known[500] + np.float32(0.01)
    cases = {
        "all valid": np.ones(1024, bool),
        "a few invalid": rng.uniform(size=1024) < 0.9,
        "valid points in two groups only": np.isin(np.arange(1024), [3, 5, 40, 41]),
        "two valid points": np.isin(np.arange(1024), [17, 900]),
        "none valid": np.zeros(1024, bool),
    }
    for name, valid in cases.items():
        dist, idx, found = P.three_nn(jnp.asarray(pts), jnp.asarray(known), jnp.asarray(valid))
        want_idx, want_found = _three_nn_oracle(pts, known, valid)
        np.testing.assert_array_equal(np.asarray(found), want_found, err_msg=name)
        np.testing.assert_array_equal(np.asarray(idx), want_idx, err_msg=name)
        want_dist = np.linalg.norm(pts[:, None].astype(np.float64) - known[want_idx], axis=-1)
        np.testing.assert_allclose(dist, np.where(want_found, want_dist, 0.0), rtol=1e-4, atol=1e-5, err_msg=name)
    assert list(np.asarray(P.three_nn(jnp.asarray(pts[:1]), jnp.asarray(known))[1][0])) == [3, 40, 500]


def test_interpolate_with_fewer_than_three_known_points():
    known_valid = jnp.array([False, True, False, False])
    feats = jnp.arange(8.0).reshape(4, 2)
    out = P.interpolate(jnp.asarray(_cloud(6, 5)), jnp.asarray(_cloud(7, 4)), feats, known_valid)
    np.testing.assert_allclose(out, np.tile([[2.0, 3.0]], (5, 1)), rtol=1e-6)
    # A point that coincides with a known point takes its feature.
    known = jnp.asarray(_cloud(8, 4))
    np.testing.assert_allclose(P.interpolate(known[1:2], known, feats), feats[1:2], rtol=1e-5)


def test_set_abstraction_and_feature_propagation_shapes_and_gradients():
    b, n = 2, 128
    xyz = jnp.asarray(np.stack([_cloud(9, n), _cloud(10, n)]))
    feats = jnp.asarray(np.random.default_rng(11).normal(size=(b, n, 1)), jnp.float32)
    valid = jnp.arange(n)[None, :] < jnp.array([[n], [100]])
    rngs = nnx.Rngs(0)
    sa = P.SetAbstractionMSG(1, 32, (0.5, 1.0), (8, 16), ((8, 16), (8, 24)), rngs=rngs)
    fp = P.FeaturePropagation((40 + 1, 32, 16), rngs=rngs)
    assert sa.out_channels == 40 and fp.out_channels == 16

    def loss(sa, fp, feats):
        c_xyz, c_feats, c_valid = sa(xyz, feats, valid)
        up = fp(xyz, c_xyz, feats, c_feats, c_valid)
        return jnp.sum(jnp.where(valid[..., None], up, 0.0) ** 2), (c_xyz, c_feats, c_valid, up)

    grad_fn = nnx.jit(nnx.grad(loss, argnums=(0, 1, 2), has_aux=True))
    (grads_sa, grads_fp, grad_in), (c_xyz, c_feats, c_valid, up) = grad_fn(sa, fp, feats)
    assert c_xyz.shape == (b, 32, 3) and c_feats.shape == (b, 32, 40) and c_valid.shape == (b, 32)
    assert up.shape == (b, n, 16) and bool(jnp.all(jnp.isfinite(up)))
    assert np.all(np.asarray(c_valid))
    # Centres are cloud points, from the valid part only.
    assert np.all(np.isin(np.asarray(c_xyz[1]), np.asarray(xyz[1, :100])))
    leaves = jax.tree.leaves(nnx.state(grads_sa)) + jax.tree.leaves(nnx.state(grads_fp))
    assert all(bool(jnp.all(jnp.isfinite(g))) for g in leaves)
    assert all(float(jnp.abs(g).sum()) > 0 for g in leaves)
    assert float(jnp.abs(grad_in).sum()) > 0 and bool(jnp.all(jnp.isfinite(grad_in)))


def test_set_abstraction_without_input_features_and_with_few_valid_points():
    xyz = jnp.asarray(_cloud(12, 64))[None]
    valid = (jnp.arange(64) < 10)[None]
    sa = P.SetAbstractionMSG(0, 16, (0.8,), (8,), ((16,),), rngs=nnx.Rngs(1))
    c_xyz, c_feats, c_valid = sa(xyz, None, valid)
    assert c_feats.shape == (1, 16, 16)
    assert int(c_valid.sum()) == 10 and bool(jnp.all(c_feats[0, 10:] == 0))


def test_nth_true_against_numpy():
    rng = np.random.default_rng(13)
    mask = rng.uniform(size=(7, 150)) < 0.2  # 150: not a multiple of the word size
    mask[3] = False
    mask[4] = True  # every bit of every word, the last word partly padding
    mask[5, 32:64] = True  # one full word between empty ones
    mask[5, :32] = mask[5, 64:] = False
    ranks = np.tile(np.arange(40), (7, 1))
    index, total = P.nth_true(jnp.asarray(mask), jnp.asarray(ranks))
    np.testing.assert_array_equal(total, mask.sum(1))
    for s in range(7):
        hits = np.flatnonzero(mask[s])
        expected = np.where(ranks[s] < len(hits), hits[np.minimum(ranks[s], max(len(hits) - 1, 0))] if len(hits) else 150, 150)
        np.testing.assert_array_equal(index[s], expected)
