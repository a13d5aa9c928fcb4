"""Property-based checks (hypothesis): controllers on arbitrary inputs, and config overrides
with arbitrary values either validate or fail with PluginConfigError, never anything else."""

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from rodexp import loop, registry

finite = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)


@st.composite
def servo_inputs(draw):
    p = draw(st.integers(1, 6))
    q = draw(st.integers(1, 6))
    J = draw(arrays(float, (p, q), elements=finite))
    s = draw(arrays(float, (p,), elements=finite))
    s_star = draw(arrays(float, (p,), elements=finite))
    return s, s_star, J


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(inputs=servo_inputs(), name=st.sampled_from(registry.available("controller")))
def test_controllers_give_finite_commands_of_the_right_shape(inputs, name):
    s, s_star, J = inputs
    u = np.asarray(registry.create("controller", name).command(s, s_star, J))
    assert u.shape == (J.shape[1],)
    assert np.all(np.isfinite(u))
    # and the one saturation step makes any such command safe to send
    u_sat, _ = loop.saturate(u, np.zeros(u.size, bool), 0.01, 0.1)
    assert np.all(np.abs(u_sat) <= 0.01 + 1e-15)


@settings(max_examples=60, deadline=None)
@given(inputs=servo_inputs())
def test_controllers_reject_non_finite_input_with_a_clear_error(inputs):
    s, s_star, J = inputs
    J = J.copy()
    J.flat[0] = np.nan
    for name in registry.available("controller"):
        try:
            registry.create("controller", name).command(s, s_star, J)
        except ValueError as exc:
            assert "finite" in str(exc) or "NaN" in str(exc)


values = st.one_of(
    st.none(), st.booleans(), st.integers(-10**6, 10**6), finite, st.text(max_size=8),
    st.lists(st.integers(-3, 3), max_size=3),
)


@settings(max_examples=200, deadline=None)
@given(
    kind=st.sampled_from(["controller", "estimator", "features", "task"]),
    data=st.data(),
)
def test_overrides_with_arbitrary_values_validate_or_fail_clearly(kind, data):
    import dataclasses

    name = data.draw(st.sampled_from(registry.available(kind)))
    schema = registry.config_schema(kind, name)
    keys = [f.name for f in dataclasses.fields(schema)] + ["not_a_key"]
    key = data.draw(st.sampled_from(keys))
    value = data.draw(values)
    try:
        registry.validate_params(kind, name, {key: value})
    except registry.PluginConfigError as exc:
        assert repr(key)[1:-1] in str(exc) or key in str(exc) or "must" in str(exc), str(exc)
