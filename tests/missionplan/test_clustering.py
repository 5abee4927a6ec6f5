import numpy as np
import pytest

from missionplan.planning.clustering import cluster_targets
from missionplan.demo import demo_targets_enu
from missionplan.errors import InfeasibleError, InputError
from missionplan.types import GeoOrigin, LocalTargets


def local(xy, w=None):
    xy = np.asarray(xy, dtype=float)
    return LocalTargets(xy_enu_m=xy, weight=np.ones(len(xy)) if w is None else w,
                        ids=tuple(str(i) for i in range(len(xy))), origin=GeoOrigin(0, 0))


def blobs(seed, centers, n=80, sd=10.0):
    rng = np.random.default_rng(seed)
    return np.vstack([rng.normal(c, sd, (n, 2)) for c in centers])


def test_silhouette_finds_separated_blobs():
    centers = [(0, 0), (500, 0), (0, 500), (500, 500), (250, 900), (900, 250)]
    cl = cluster_targets(local(blobs(1, centers)), n_vehicles=4, seed=0)
    assert cl.k == 6
    assert set(np.bincount(cl.labels)) == {80}
    assert cl.silhouette == max(cl.silhouette_by_k.values())
    assert min(cl.silhouette_by_k) == 4  # the search starts at K = N


def test_demo_scenario_has_five_clusters():
    cl = cluster_targets(local(demo_targets_enu(0)), n_vehicles=4, seed=0)
    assert cl.k == 5
    assert sorted(np.bincount(cl.labels), reverse=True) == list(np.bincount(cl.labels))


def test_fixed_k_and_determinism():
    xy = blobs(2, [(0, 0), (300, 0), (0, 300)])
    a = cluster_targets(local(xy), n_vehicles=2, k=3, seed=7)
    b = cluster_targets(local(xy), n_vehicles=2, k=3, seed=7)
    assert a.k == 3 and np.array_equal(a.labels, b.labels)
    assert np.allclose(a.centers_enu_m, b.centers_enu_m)


def test_too_few_targets():
    with pytest.raises(InfeasibleError, match="3 targets for 4 vehicles"):
        cluster_targets(local([[0, 0], [1, 1], [2, 2]]), n_vehicles=4)


def test_bad_k():
    with pytest.raises(InputError, match="--clusters"):
        cluster_targets(local(blobs(0, [(0, 0)])), n_vehicles=1, k=0)


@pytest.mark.parametrize("seed", range(3))
def test_silhouette_equals_scikit_learn(seed):
    from sklearn.metrics import silhouette_score

    from missionplan.planning.clustering import _Silhouette

    rng = np.random.default_rng(seed)
    xy = rng.normal(0, 50, (300, 2))
    labels = rng.integers(0, 5, 300)
    labels[0] = 4  # make sure the top label exists
    ours = _Silhouette(xy, seed).score(labels)
    assert ours == pytest.approx(silhouette_score(xy, labels), abs=1e-12)


# --------------------------------------------------------------------------- swarm scale


def test_neighbour_silhouette_equals_scikit_learn_on_its_rows():
    from sklearn.metrics import silhouette_samples

    from missionplan.planning.clustering import _NeighbourSilhouette

    rng = np.random.default_rng(3)
    xy = rng.normal(0, 1, (2500, 2)) * [60, 25]
    # 40 strips: most rows need only neighbouring strips, the far-apart ones fall back
    labels = np.unique(np.digitize(xy[:, 0], np.linspace(-150, 150, 40)), return_inverse=True)[1]
    rows = np.sort(rng.choice(len(xy), 400, replace=False))
    ours = _NeighbourSilhouette(xy, rows).score(labels)
    assert ours == pytest.approx(silhouette_samples(xy, labels)[rows].mean(), abs=1e-12)


def grid_blobs(seed, side, n, sd=8.0):
    centers = [(400.0 * (j % side), 400.0 * (j // side)) for j in range(side * side)]
    return blobs(seed, centers, n=n, sd=sd), len(centers)


@pytest.mark.slow
def test_large_path_finds_grid_blobs_and_is_deterministic(monkeypatch):
    import missionplan.planning.clustering as c

    monkeypatch.setattr(c, "LARGE_WORK", 1)
    monkeypatch.setattr(c, "SEARCH_SAMPLE_MIN", 3000)
    xy, k_true = grid_blobs(4, 7, 120)            # 49 blobs of 120
    a = cluster_targets(local(xy), n_vehicles=45, seed=5)
    b = cluster_targets(local(xy), n_vehicles=45, seed=5)
    assert a.k == k_true
    assert set(np.bincount(a.labels)) == {120}
    assert np.array_equal(a.labels, b.labels) and np.array_equal(a.centers_enu_m, b.centers_enu_m)
    assert min(a.silhouette_by_k) == 45 and a.silhouette == max(a.silhouette_by_k.values())


def test_large_path_fixed_k_and_weights(monkeypatch):
    import missionplan.planning.clustering as c

    monkeypatch.setattr(c, "LARGE_WORK", 1)
    xy, k_true = grid_blobs(6, 4, 200)
    w = np.random.default_rng(0).uniform(0.5, 2.0, len(xy))
    cl = cluster_targets(local(xy, w), n_vehicles=3, k=k_true, seed=1)
    assert cl.k == k_true and set(np.bincount(cl.labels)) == {200}
    for j in range(cl.k):
        sel = cl.labels == j
        assert np.allclose(cl.centers_enu_m[j], np.average(xy[sel], axis=0, weights=w[sel]))
    assert list(cl.silhouette_by_k) == [k_true]


def test_lloyd_fills_empty_clusters():
    from missionplan.planning.clustering import _lloyd

    xy = blobs(0, [(0, 0), (1000, 0)], n=50)
    # two centres far from everything: both start empty and are moved onto data
    labels, centers, _ = _lloyd(xy, np.ones(len(xy)), np.array([[0.0, 0.0], [1e6, 1e6], [-1e6, 0.0]]), 50)
    assert len(np.unique(labels)) == 3
