"""Session 37 probe only: with RETD3_PROBE_BF16=1, every flax Dense computes in bfloat16 (float32
parameters; layers of fewer than 64 outputs return float32), in any process started with this
folder on PYTHONPATH. Used to try mixed precision end to end without changing the package."""
import os

if os.environ.get("RETD3_PROBE_BF16") == "1":
    import flax.linen as nn
    import jax
    import jax.numpy as jnp

    _Dense = nn.Dense

    class MixedDense(_Dense):
        @nn.compact
        def __call__(self, x):
            kernel = self.param("kernel", self.kernel_init, (x.shape[-1], self.features), self.param_dtype)
            out_dtype = jnp.float32 if self.features < 64 else jnp.bfloat16
            y = jax.lax.dot_general(x.astype(jnp.bfloat16), kernel.astype(jnp.bfloat16),
                                    (((x.ndim - 1,), (0,)), ((), ())), preferred_element_type=out_dtype)
            if self.use_bias:
                y = y + self.param("bias", self.bias_init, (self.features,), self.param_dtype).astype(out_dtype)
            return y

    nn.Dense = MixedDense
