"""Parameters are validated once, with messages that name the parameter and its range;
presets carry the paper's values; a Params object cannot be changed in place."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from mrpca.core import PARAMETERS, InvalidParameters, Params, denoise, synthetic
from mrpca.core.mrpca import CloudFrame

#: (field, bad value, words the message must contain: the name and the allowed range)
INVALID = [
    ("k", 2, ["k", ">= 3"]),
    ("k", 0, ["k", ">= 3"]),
    ("k", 30.5, ["k", "integer"]),
    ("k", "30", ["k", "integer"]),
    ("k", True, ["k", "integer"]),
    ("k", None, ["k", "integer"]),
    ("iterations", 0, ["iterations", ">= 1"]),
    ("rpca_iters", 0, ["rpca_iters", ">= 1"]),
    ("rpca_iters", -5, ["rpca_iters", ">= 1"]),
    ("tol", -1e-6, ["tol", ">= 0"]),
    ("tau", -1e-6, ["tau", ">= 0"]),
    ("tau", math.nan, ["tau", ">= 0"]),
    ("tau", math.inf, ["tau", ">= 0"]),
    ("tau", 1e308, ["tau", "<= 1e+09"]),  # (P6) would overflow: the job failing at 99%
    ("density_ref", -1.0, ["density_ref", ">= 0"]),
    ("lambda0", -0.5, ["lambda0", ">= 0"]),
    ("lambda0", math.nan, ["lambda0", ">= 0"]),
    ("lambda0", "lots", ["lambda0", "number"]),
    ("lambda0", [1.0], ["lambda0", "number"]),
    ("sigma_theta", 0.0, ["sigma_theta", "> 0"]),
    ("sigma_theta", -15.0, ["sigma_theta", "> 0"]),
    ("sigma_theta", math.nan, ["sigma_theta", "> 0"]),
    ("sigma_theta", False, ["sigma_theta", "number"]),
    ("init", "random", ["init", "'pca'", "'canonical'"]),
    ("solver", "svd", ["solver", "'exact'", "'procrustes'"]),
    ("scale", 1.0, ["scale", "'rms'", "'bbox'"]),
    ("engine", "gpu", ["engine", "'numba'", "'numpy'"]),
]


@pytest.mark.parametrize(("name", "value", "words"), INVALID,
                         ids=[f"{n}={v!r}" for n, v, _ in INVALID])
def test_invalid_parameter_is_rejected_naming_it_and_its_range(name, value, words):
    with pytest.raises(InvalidParameters) as err:
        Params(**{name: value})
    message = str(err.value)
    assert "\n" not in message
    for word in words:
        assert word in message
    assert repr(value) in message  # and the offending value


@pytest.mark.parametrize(("name", "value", "words"), INVALID[:3] + INVALID[-3:])
def test_invalid_parameter_is_rejected_by_every_way_in(name, value, words):
    for build in (lambda: Params.from_dict({name: value}),
                  lambda: Params().replace(**{name: value}),
                  lambda: Params.faithful(**{name: value}),
                  lambda: Params.table1("fandisk", **{name: value})):
        with pytest.raises(InvalidParameters, match=name):
            build()


@pytest.mark.parametrize(("name", "value"), [("tau", "0.1"), ("lambda0", b"2"),
                                             ("sigma_theta", np.True_)])
def test_text_and_booleans_are_not_numbers_for_float_parameters(name, value):
    """As for the integer parameters (k="30" is refused): a JSON body or a config file
    that quotes a number, or a numpy boolean, is a mistake to report, not to guess at."""
    with pytest.raises(InvalidParameters, match=name):
        Params(**{name: value})


def test_boundary_values_are_accepted():
    p = Params(k=3, iterations=1, rpca_iters=1, tol=0.0, tau=0.0, lambda0=0.0,
               sigma_theta=1e-9)
    assert (p.k, p.iterations, p.rpca_iters, p.tol, p.tau, p.lambda0) == (3, 1, 1, 0, 0, 0)


EXTREMES = [dict(k=3), dict(rpca_iters=1), dict(tol=0.0, rpca_iters=3),
            dict(lambda0=0.0, tau=0.0), dict(lambda0=1e300), dict(tau=1e9),
            dict(sigma_theta=1e9), dict(sigma_theta=1e-9, tau=0.0),
            dict(sigma_theta=1e-300, tau=0.0)]


@pytest.mark.parametrize("extreme", EXTREMES, ids=lambda d: ",".join(f"{k}={v:g}"
                                                                     for k, v in d.items()))
def test_every_accepted_parameter_value_gives_a_finite_result(extreme):
    """What validation lets through must denoise: no NaN, no error from deep inside.
    (sigma_theta -> 0 drives every weight of eq. (2), a point's own included, to 0; with
    tau = 0 the update (P6) is then 0/0.)"""
    cloud = synthetic.two_planes(500, 150.0, noise=0.01, outliers=0.05, seed=0)
    res = denoise(cloud.points, Params(**{"k": 10, "iterations": 3, **extreme}))
    assert np.isfinite(res.positions).all()
    assert np.isfinite(res.normals).all()
    assert np.isfinite(res.outlier_score).all()


@pytest.mark.parametrize("name", ["curvature_sigma", "boundary_blur"])
def test_a_noise_width_wider_than_the_cloud_is_refused_before_the_work(name):
    """curvature_sigma and boundary_blur are widths in the cloud's units: one past the
    cloud's own size is a mistake (curvature_sigma 1e308 overflowed sigma^2 x H and
    failed the job at its end; boundary_blur 1e300 moved the open boundaries' points
    three times as far as the default)."""
    pts = synthetic.two_planes(500, 150.0, noise=0.01, seed=0).points
    with pytest.raises(InvalidParameters, match=f"{name} 1e\\+300 is wider than the whole "
                                                "cloud"):
        denoise(pts, Params(k=10, iterations=1, **{name: 1e300}))


def test_numpy_numbers_and_whole_floats_are_normalised_to_python_types():
    p = Params(k=np.int64(40), iterations=7.0, tau=np.float32(0.5))
    assert p.k == 40 and type(p.k) is int
    assert p.iterations == 7 and type(p.iterations) is int
    assert p.tau == 0.5 and type(p.tau) is float


def test_unknown_names_in_from_dict_are_rejected_and_listed():
    with pytest.raises(InvalidParameters) as err:
        Params.from_dict({"k": 30, "neighbours": 12, "sigma": 3})
    message = str(err.value)
    assert "neighbours" in message and "sigma" in message
    assert "sigma_theta" in message  # the known names are offered


def test_unknown_preset_is_rejected_listing_the_known_ones():
    with pytest.raises(InvalidParameters) as err:
        Params.preset("teapot")
    assert "teapot" in str(err.value) and "fandisk" in str(err.value)
    with pytest.raises(InvalidParameters, match="teapot"):
        Params.table1("teapot")


def test_params_are_immutable():
    p = Params()
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.k = 50
    assert p.replace(k=50).k == 50 and p.k == Params().k


def test_params_round_trip_through_a_dict():
    p = Params.faithful(k=44, tau=0.25)
    assert Params.from_dict(p.to_dict()) == p


PAPER = dict(k=30, iterations=5, rpca_iters=50, tol=1e-6, lambda0=1.0, sigma_theta=15.0,
             tau=1e-6)


def _values(p: Params, names) -> dict:
    return {n: getattr(p, n) for n in names}


def test_paper_preset_has_the_recommended_values():
    assert _values(Params.paper(), PAPER) == PAPER


def test_faithful_preset_is_the_paper_algorithm_with_the_recommended_values():
    p = Params.faithful()
    assert _values(p, PAPER) == PAPER
    assert (p.init, p.solver, p.scale) == ("canonical", "procrustes", "bbox")
    assert p.is_faithful and not Params().is_faithful


#: Table 1 of the paper: K, lambda0, r, t, tol, sigma_theta (degrees), tau
TABLE1 = {
    "Fandisk": (30, 1, 20, 100, 1e-12, 15, 1e-6),
    "Box": (100, 1, 10, 50, 1e-6, 15, 1e-6),
    "Armadillo": (30, 1, 5, 50, 1e-6, 30, 1e-6),
    "Anchor": (30, 1.0, 5, 50, 1e-6, 45, 100),
    "Ramesses": (100, 1, 10, 100, 1e-12, 20, 1e-6),
    "Ball": (100, 1, 3, 100, 1e-12, 15, 1e-6),
    "Face": (30, 1.0, 10, 50, 1e-6, 30, 1e-6),
    "Fertility": (30, 0.5, 3, 50, 1e-6, 30, 1e-6),
    "Carter": (300, 0.35, 5, 100, 1e-12, 15, 1e-6),
    "Iron Vise": (100, 0.1, 20, 100, 1e-12, 20, 1e-4),
    "Vienna Cathedral": (150, 1.0, 5, 50, 1e-6, 20, 0.1),
    "Shutter": (100, 1.0, 10, 100, 1e-12, 15, 0.1),
    "Octahedron": (100, 2, 12, 100, 1e-12, 15, 1e-6),
}
_ROW = ("k", "lambda0", "iterations", "rpca_iters", "tol", "sigma_theta", "tau")


@pytest.mark.parametrize("model", TABLE1)
def test_table1_preset_has_the_papers_row(model):
    p = Params.table1(model)
    assert _values(p, _ROW) == dict(zip(_ROW, TABLE1[model], strict=True))
    assert p.is_faithful
    assert Params.preset(model) == p


def test_every_parameter_documents_its_paper_symbol_range_and_meaning():
    fields = {f.name for f in dataclasses.fields(Params)}
    assert {spec.name for spec in PARAMETERS} == fields
    for spec in PARAMETERS:
        assert spec.help and spec.range_text()
    symbols = {spec.name: spec.symbol for spec in PARAMETERS}
    assert (symbols["k"], symbols["iterations"], symbols["rpca_iters"]) == ("K", "r", "t")


def test_one_iteration_asks_for_resolved_parameters_by_name():
    # iterate() is the per-tile entry point: a choice left at 'auto' must be named, not
    # fail later as a comparison of a string with a number
    from mrpca.core.mrpca import CloudFrame, iterate

    pts = synthetic.two_planes(600, angle=150, noise=0.01, seed=0).points
    local = pts - pts.mean(axis=0)
    with pytest.raises(ValueError, match="boundary_blur, curvature_sigma, crease_k, side_gate, "
                                         "spread_iterations, bilateral_passes .*"
                                         "CloudFrame.resolve"):
        iterate(local, local, None, 1.0, Params(k=20))
    frame = CloudFrame.of(pts, Params(k=20))
    res = iterate(local, local, None, frame.lam, frame.resolve(Params(k=20)))
    assert res.positions.shape == local.shape and np.isfinite(res.positions).all()


def test_a_frame_keeps_an_explicit_k_and_refuses_an_auto_it_cannot_resolve():
    # a frame is the whole cloud's figures; resolving parameters with it fills in the
    # automatic choices only, and says so where it has nothing to fill them in from
    from mrpca.core.mrpca import CloudFrame

    pts = synthetic.two_planes(2000, angle=150, noise=0.01, seed=0).points
    frame = CloudFrame.of(pts, Params())
    assert frame.resolve(Params()).k == frame.k
    assert frame.resolve(Params(k=frame.k + 3)).k == frame.k + 3
    # a frame built for an explicit K (and blur) still resolves 'auto' from its noise
    fixed = CloudFrame.of(pts, Params(k=25, boundary_blur=0.5))
    assert fixed.k == 25 and fixed.resolve(Params()) == frame.resolve(Params())
    bare = CloudFrame.of(pts, Params(k=20, iterations=6, sigma_theta=15, similarity="angle",
                                     normal_source="best", boundary_blur=0, curvature_sigma=0,
                                     crease_k=0, side_gate=0, spread_iterations=0,
                                     bilateral_passes=0))
    assert bare.noise is None
    with pytest.raises(ValueError, match="k, iterations, sigma_theta, similarity, "
                                         "normal_source, boundary_blur, curvature_sigma, "
                                         "crease_k, side_gate, spread_iterations, "
                                         "bilateral_passes, density_ref='auto' "
                                         "needs"):
        bare.resolve(Params())


@pytest.mark.parametrize("make, match", [
    (lambda: Params(kk=1), r"unknown parameter\(s\) kk; known: k, iterations"),
    (lambda: Params().replace(sigma=3), r"unknown parameter\(s\) sigma; known"),
    (lambda: Params.from_dict(None), "must be a mapping of names to values, got NoneType"),
    (lambda: Params.preset("nope"), "unknown preset 'nope'; known: default, paper, faithful"),
    (lambda: Params(k=1e30), r"k \(K\) must be 'auto' or an integer >= 3, got 1e\+30"),
])
def test_misspelt_or_malformed_parameters_are_invalid_parameters(make, match):
    with pytest.raises(InvalidParameters, match=match):
        make()


def test_a_preset_name_is_taken_in_any_case():
    assert Params.preset("Paper") == Params.paper()
    assert Params.preset("FAITHFUL") == Params.faithful()
    assert Params.preset("Default", k=40) == Params(k=40)


@pytest.mark.parametrize("call", ["denoise", "denoise_steps", "denoise_tiled"])
def test_a_dict_of_parameters_is_refused_with_how_to_make_one(call):
    import mrpca.core as core
    import mrpca.worker as worker

    fn = getattr(core, call, None) or getattr(worker, call)
    pts = np.random.default_rng(0).random((200, 3))
    with pytest.raises(InvalidParameters, match=r"Params\(\*\*d\) or Params.from_dict\(d\)"):
        fn(pts, {"k": 10})


@pytest.mark.parametrize("workers", [0, -2, 1.5, True])
def test_a_bad_worker_count_is_named(workers):
    from mrpca.core import denoise

    pts = np.random.default_rng(0).random((200, 3))
    with pytest.raises(InvalidParameters, match="workers must be -1"):
        denoise(pts, Params(k=10, iterations=1), workers=workers)


def test_words_in_any_case_and_numpy_whole_floats_are_taken_as_the_cli_takes_them():
    p = Params(solver="IRLS", similarity="Curved", k="AUTO", iterations=np.float32(4))
    assert (p.solver, p.similarity, p.k, p.iterations) == ("irls", "curved", "auto", 4)
    assert type(p.iterations) is int
    with pytest.raises(InvalidParameters, match="k \\(K\\) must be"):
        Params(k=np.float32(4.5))
    with pytest.raises(InvalidParameters, match="unknown Table 1 model None"):
        Params.table1(None)


def test_a_frame_or_progress_that_does_not_fit_the_call_is_invalid_parameters():
    pts = synthetic.two_planes(2000, 150.0, noise=0.01, seed=0).points
    cases = [(dict(progress="x"), "progress must be a callable"),
             (dict(frame="x"), "frame must be a CloudFrame"),
             (dict(frame=CloudFrame.of(pts[:1000], Params())), "a cloud of 1000 points"),
             (dict(frame=CloudFrame.of(pts * 1000 + 5e5, Params.faithful())),
              "another cloud's \\(its bounding box"),
             (dict(frame=CloudFrame.of(pts, Params())), "another lambda0 or scale")]
    for kw, match in cases:
        with pytest.raises(InvalidParameters, match=match):
            denoise(pts, Params.faithful(iterations=1), **kw)
    bare = CloudFrame.of(pts, Params(k=20, iterations=1, sigma_theta=15, similarity="angle",
                                     normal_source="best", boundary_blur=0, curvature_sigma=0,
                                     crease_k=0, side_gate=0, spread_iterations=0,
                                     bilateral_passes=0))
    with pytest.raises(InvalidParameters, match="need the frame's noise estimate"):
        denoise(pts, Params(), frame=bare)
    fitting = Params(k=20, iterations=1)
    same = denoise(pts, fitting, frame=CloudFrame.of(pts, fitting)).positions
    np.testing.assert_array_equal(same, denoise(pts, fitting).positions)


def test_a_frame_reused_with_other_params_reports_what_the_run_used():
    # found by a user test: the result's frame kept the K and blur it was built with
    pts = synthetic.two_planes(2000, 150.0, noise=0.01, seed=0).points
    frame = CloudFrame.of(pts, Params(k=20, iterations=1))
    other = Params(k=30, iterations=1, boundary_blur=0.002)
    got = denoise(pts, other, frame=frame)
    assert (got.frame.k, got.frame.boundary_blur) == (30, 0.002) == \
        (got.params.k, got.params.boundary_blur)
    assert got.frame.curvature_sigma == got.params.curvature_sigma
    assert got.frame == CloudFrame.of(pts, other)


def test_an_integer_too_large_for_a_float_is_a_parameter_error():
    # found by a user test: OverflowError from float(10**400)
    with pytest.raises(InvalidParameters, match="tol .* must be a finite number"):
        Params(tol=10**400)
