"""Programs compiled ahead in the background (nsmass.inference.ahead): their first call finds
them compiled, and gives the numbers a plain call gives."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nsmass.inference import ahead

def test_a_program_compiled_ahead_is_not_compiled_again_and_gives_the_same_numbers(compile_events):
    @jax.jit
    def f(a, b):
        return jnp.linalg.cholesky(a @ a.T + jnp.eye(a.shape[0])) @ b

    a = jnp.asarray(np.random.default_rng(0).normal(size=(37, 37)))
    b = jnp.arange(37.0)
    before = len(compile_events)
    ahead.start(("test", 1), f, jax.ShapeDtypeStruct(a.shape, a.dtype), b)
    ahead.wait(("test", 1))
    assert len(compile_events) == before + 1 and ("test", 1) not in ahead.pending()
    got = f(a, b)
    assert len(compile_events) == before + 1  # the call found it compiled
    assert compile_events[-1] == "jit(f)"
    want = np.linalg.cholesky(np.asarray(a) @ np.asarray(a).T + np.eye(37)) @ np.asarray(b)
    np.testing.assert_allclose(got, want, rtol=1e-12 if a.dtype == jnp.float64 else 1e-5)


def test_a_failed_compilation_is_left_to_the_real_call_and_discard_forgets():
    @jax.jit
    def g(a):
        return a @ a  # (3,) @ (3,) is fine; (2, 3) @ (2, 3) fails to trace

    ahead.start(("test", 2), g, jax.ShapeDtypeStruct((2, 3), jnp.float32))
    ahead.wait(("test", 2))  # no error here
    with pytest.raises(TypeError):
        g(jnp.ones((2, 3)))
    ahead.start(("test", 3), g, jax.ShapeDtypeStruct((3,), jnp.float32))
    ahead.discard(lambda k: k == ("test", 3))
    assert ("test", 3) not in ahead.pending()
