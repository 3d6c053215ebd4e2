"""RefNet ``f``: the implicit template, a signed-distance MLP in canonical space (paper §3.1).

Shape letters
-------------
``...`` any leading dimensions (e.g. ``B, N``), ``H`` hidden width, ``E`` encoded input width
(``3 + 6 * pos_enc_freqs``).

Conventions and choices (where docs/design.md §3 and the paper leave them open)
---------------------------------------------------------------------
* Input ``x`` is in metres, in the canonical (template rest pose) global frame; the output is a
  signed distance in metres, negative inside.
* The MLP works in *normalised* coordinates ``u = (x - centre) / scale`` and returns
  ``f(x) = scale * mlp(u)``. A hand is ~0.2 m across, so in metres the pre-activations would be
  ~1e-2, the same size as the soft-plus knee ``log 2 / β`` (β = 100), and the network would be
  almost linear. ``scale`` (default 0.1 m) makes ``u`` O(1). Because ``f`` is ``scale`` times a
  function of ``x / scale``, its gradient w.r.t. ``x`` is the MLP's gradient w.r.t. ``u``:
  a true SDF in ``u`` is a true SDF (``‖∇f‖ = 1``) in metres.
* Geometric initialisation (IGR, Gropp et al. 2020; SAL; the IDR code for the skip and
  positional-encoding columns): hidden weights ``N(0, 2 / out)``, biases 0; the output layer
  ``N(√π / √H, 1e-4)`` with bias ``-radius / scale``; the encoded (sin/cos) columns of the first
  layer and of each skip layer start at zero, so with or without positional encoding the initial
  SDF is ≈ ``|x - centre| - sphere_radius``. Then the output layer is calibrated (scaled and
  shifted, deterministically, on Fibonacci points of that sphere) so that the mean radial
  derivative there is 1 and the mean SDF 0; with H = 256 the remaining error on the sphere is
  ~5–10 % of the radius and ``‖∇f‖`` is within ~10 % of 1 on average (random-feature anisotropy).
* Skip connections as in IGR/IDR: for ``l`` in ``skip_in`` the encoded input is concatenated to
  the input of linear layer ``l`` (0-based) and the result divided by √2; layer ``l - 1`` then
  outputs ``H - E`` features so that the width stays ``H``.
* ``layers`` counts the hidden layers of width ``H``; there are ``layers + 1`` linear layers (the
  last maps to the scalar SDF). Activation: ``softplus(β)``, smooth, so ``∇f`` and its
  derivatives (needed by E_norm / E_IGR) exist.
* Positional encoding (NeRF): ``[u, sin(2^k π u), cos(2^k π u)]`` for ``k = 0..F-1``, on the
  normalised ``u``, the identity part kept.
* ``centre`` is a registered buffer (saved in the state dict, moves with ``.to``); pass the
  template's centroid.
* **Training's SDF gradient** (:meth:`RefNet.value_and_gradient`): E_norm and E_IGR need ``∇f``
  differentiable w.r.t. the parameters and the input. ``gradient(create_graph=True)`` gets it
  from autograd's double backward (the soft-plus's backward differentiated once more, a dozen
  elementwise passes per layer). :class:`_ValueAndGradient` instead writes the MLP's gradient
  pass out (``δ_l = (∂o/∂h_l) ⊙ σ(βz_l)``, ``∂o/∂a_l = δ_l W_l``) and its adjoint by hand: the
  same six matmuls per layer as autograd, but the value and slope from one soft-plus pass and
  the second derivative ``β σ (1 − σ) δ̄ D`` from one more, each a single loop of the compiled
  kernel's polynomials (:func:`phrit.nets.fused.softplus_and_slope`, float32 on CPU; torch
  passes otherwise). Equal to the autograd form to
  float round-off (``tests/nets/test_refnet.py``: values, ``∇f``, and every parameter's and the
  input's gradient of a loss on both, in float64). Its backward is not itself differentiable
  (nothing differentiates E_norm twice); with positional encoding the autograd form is used.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor, nn

from phrit.nets import fused
from phrit.nets.activations import Softplus, softplus_value_and_slope


def positional_encoding(u: Tensor, freqs: int) -> Tensor:
    """NeRF positional encoding ``(..., 3) -> (..., 3 + 6 * freqs)``: ``[u, sin, cos]``.

    Frequencies ``2^k π`` for ``k = 0..freqs-1``; ``freqs = 0`` returns ``u`` unchanged.
    """
    if freqs == 0:
        return u
    bands = (2.0 ** torch.arange(freqs, dtype=u.dtype, device=u.device)) * math.pi  # (F,)
    scaled = (u[..., None, :] * bands[:, None]).flatten(-2)  # (..., 3F)
    return torch.cat([u, torch.sin(scaled), torch.cos(scaled)], dim=-1)


class RefNet(nn.Module):
    """Canonical SDF MLP ``x (..., 3) -> d (...)``, metres.

    Args:
        hidden: width ``H`` of the hidden layers.
        layers: number of hidden layers (``layers + 1`` linear layers in all).
        skip_in: indices (0-based, in ``1..layers``) of the linear layers whose input gets the
            encoded input concatenated.
        pos_enc_freqs: number of positional-encoding frequencies ``F`` (0 = none).
        softplus_beta: β of the soft-plus activation.
        geometric_init: start as the SDF of a sphere (see the module docstring).
        sphere_radius: radius of that sphere, metres.
        centre: (3,) centre of that sphere and of the normalisation, metres (default origin).
        scale: normalisation length, metres (``u = (x - centre) / scale``).
    """

    def __init__(
        self,
        hidden: int = 256,
        layers: int = 8,
        skip_in: Sequence[int] = (4,),
        pos_enc_freqs: int = 0,
        softplus_beta: float = 100.0,
        geometric_init: bool = True,
        sphere_radius: float = 0.08,
        centre: Sequence[float] | Tensor | None = None,
        scale: float = 0.1,
    ) -> None:
        super().__init__()
        if hidden < 1 or layers < 1:
            raise ValueError(
                f"hidden and layers must be >= 1, got hidden={hidden}, layers={layers}"
            )
        if pos_enc_freqs < 0:
            raise ValueError(f"pos_enc_freqs must be >= 0, got {pos_enc_freqs}")
        if not scale > 0 or not sphere_radius > 0:
            raise ValueError(
                f"scale and sphere_radius must be > 0, got scale={scale}, "
                f"sphere_radius={sphere_radius}"
            )
        skip_in = tuple(int(s) for s in skip_in)
        bad = [s for s in skip_in if not 1 <= s <= layers]
        if bad:
            raise ValueError(f"skip_in: layer indices must lie in 1..{layers}, got {bad}")
        enc_dim = 3 + 6 * pos_enc_freqs
        if skip_in and hidden <= enc_dim:
            raise ValueError(
                f"hidden={hidden} must exceed the encoded input width {enc_dim} to use skip_in"
            )
        centre_t = torch.zeros(3) if centre is None else torch.as_tensor(centre).float()
        if centre_t.shape != (3,) or not torch.isfinite(centre_t).all():
            raise ValueError(f"centre: expected 3 finite numbers, got {centre_t.tolist()}")
        self.register_buffer("centre", centre_t.clone())
        self.scale = float(scale)
        self.pos_enc_freqs = int(pos_enc_freqs)
        self.skip_in = skip_in
        self.enc_dim = enc_dim
        self.sphere_radius = float(sphere_radius)

        in_dims = [enc_dim] + [hidden] * layers  # input width of linear layer l
        out_dims = [hidden] * layers + [1]
        for s in skip_in:
            out_dims[s - 1] = hidden - enc_dim
        self.linears = nn.ModuleList(
            nn.Linear(i, o) for i, o in zip(in_dims, out_dims, strict=True)
        )
        self.activation = Softplus(beta=softplus_beta)
        if geometric_init:
            self._geometric_init()

    @torch.no_grad()
    def _geometric_init(self) -> None:
        last = len(self.linears) - 1
        for idx, lin in enumerate(self.linears):
            out_dim, in_dim = lin.weight.shape
            if idx == last:
                nn.init.normal_(lin.weight, mean=math.sqrt(math.pi) / math.sqrt(in_dim), std=1e-4)
                nn.init.constant_(lin.bias, -self.sphere_radius / self.scale)
                continue
            nn.init.normal_(lin.weight, 0.0, math.sqrt(2.0) / math.sqrt(out_dim))
            nn.init.zeros_(lin.bias)
            if self.pos_enc_freqs > 0:
                if idx == 0:
                    lin.weight[:, 3:] = 0.0
                elif idx in self.skip_in:
                    lin.weight[:, -(self.enc_dim - 3) :] = 0.0
        self._calibrate_sphere()

    @torch.no_grad()
    def _calibrate_sphere(self, n: int = 512) -> None:
        """Rescale / shift the output layer so that, over ``n`` Fibonacci points of the sphere,
        the mean radial derivative is 1 and the mean SDF is 0 (removes the random init's
        systematic error; its anisotropy remains)."""
        i = torch.arange(n, dtype=torch.float32) + 0.5
        polar = torch.acos(1.0 - 2.0 * i / n)
        azim = math.pi * (1.0 + math.sqrt(5.0)) * i
        dirs = torch.stack(
            [
                torch.cos(azim) * torch.sin(polar),
                torch.sin(azim) * torch.sin(polar),
                torch.cos(polar),
            ],
            dim=-1,
        ).to(self.centre)
        x = self.centre + self.sphere_radius * dirs
        _, grad = self.gradient(x, create_graph=False)
        radial = (grad * dirs).sum(-1).mean()
        last = self.linears[-1]
        if radial > 0:
            last.weight /= radial
            last.bias /= radial
        last.bias -= self(x).mean() / self.scale

    def forward(self, x: Tensor) -> Tensor:
        """Signed distance ``(..., 3) -> (...)``, metres."""
        if x.shape[-1:] != (3,):
            raise ValueError(f"x: expected shape (..., 3), got {tuple(x.shape)}")
        u = (x - self.centre) / self.scale
        enc = positional_encoding(u, self.pos_enc_freqs)
        h = enc
        last = len(self.linears) - 1
        for idx, lin in enumerate(self.linears):
            if idx in self.skip_in:
                h = torch.cat([h, enc], dim=-1) / math.sqrt(2.0)
            h = lin(h)
            if idx < last:
                h = self.activation(h)
        return h.squeeze(-1) * self.scale

    def value_and_gradient(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """SDF and its spatial gradient, both differentiable (first order) w.r.t. the
        parameters and ``x``: ``x (N, 3) -> (d (N,), ∇d (N, 3))``, metres.

        The training form of ``gradient(x, create_graph=True)`` (same values to round-off,
        module docstring): a hand-written gradient pass and adjoint. Falls back to that
        autograd form with positional encoding.
        """
        if x.ndim != 2 or x.shape[-1] != 3:
            raise ValueError(f"x: expected shape (N, 3), got {tuple(x.shape)}")
        if self.pos_enc_freqs > 0:
            return self.gradient(x, create_graph=True)
        params = [t for lin in self.linears for t in (lin.weight, lin.bias)]
        return _ValueAndGradient.apply(
            x, self.centre, self.scale, self.activation.beta, self.skip_in, *params
        )

    def gradient(self, x: Tensor, create_graph: bool = True) -> tuple[Tensor, Tensor]:
        """SDF and its spatial gradient: ``x (..., 3) -> (d (...), ∇d (..., 3))``.

        Works under ``torch.no_grad()`` too. With ``create_graph=True`` (training) the gradient
        is itself differentiable (for E_norm / E_IGR); if ``x`` already requires grad (e.g. it is
        the output of a DeformNet), ``∇d`` is w.r.t. that ``x`` and the graph back to its
        inputs is kept.
        """
        with torch.enable_grad():
            if not x.requires_grad:
                x = x.detach().requires_grad_(True)
            d = self(x)
            (grad,) = torch.autograd.grad(
                d, x, grad_outputs=torch.ones_like(d), create_graph=create_graph
            )
        return d, grad


class _ValueAndGradient(torch.autograd.Function):
    """``(x (N, 3), centre, scale, β, skip_in, W_0, b_0, ..., W_L, b_L) -> (f (N,), ∇f (N, 3))``
    of the RefNet MLP without positional encoding, with a hand-written backward (module
    docstring). Notation: ``a_l`` input of linear layer ``l``, ``z_l = a_l W_lᵀ + b_l``,
    ``s_l = σ(β z_l)``, ``h_l = softplus_β(z_l)``, ``o = z_L``; ``D_l = ∂o/∂h_l``,
    ``δ_l = D_l ⊙ s_l``, ``G_l = ∂o/∂a_l = δ_l W_l``; ``∇f = ∂o/∂u`` (``f = scale · o``,
    ``u = (x − centre) / scale``)."""

    @staticmethod
    def forward(ctx, x, centre, scale, beta, skip_in, *params):
        weights, biases = params[0::2], params[1::2]
        last = len(weights) - 1
        r2 = 1.0 / math.sqrt(2.0)
        u = (x - centre) / scale
        inputs, slopes = [], []
        a = u
        for idx in range(last + 1):
            if idx in skip_in:
                a = torch.cat([a, u], dim=-1).mul_(r2)
            inputs.append(a)
            z = torch.addmm(biases[idx], a, weights[idx].t())
            if idx < last:
                pair = fused.softplus_and_slope(z, beta)  # one pass; None without the kernel
                a, s = pair if pair is not None else softplus_value_and_slope(z, beta)
                slopes.append(s)
        f = z.squeeze(-1) * scale
        # the gradient pass, from the output down
        grad_u = torch.zeros_like(u)
        dh, deltas, g = [None] * last, [None] * last, None
        for idx in range(last - 1, -1, -1):
            nxt = idx + 1
            g_next = weights[last] if nxt == last else g  # (1, H) broadcasts at the output
            if nxt in skip_in:
                width = weights[idx].shape[0]
                grad_u.add_(g_next[:, width:].expand_as(u), alpha=r2)
                d = g_next[:, :width] * r2
            else:
                d = g_next
            dh[idx] = d
            deltas[idx] = d * slopes[idx]
            g = deltas[idx] @ weights[idx]
        grad_u.add_(g)
        ctx.save_for_backward(*weights, *inputs, *slopes, *dh, *deltas)
        ctx.meta = (len(weights), float(scale), float(beta), tuple(skip_in))
        return f, grad_u

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, f_bar, grad_bar):
        nlin, scale, beta, skip_in = ctx.meta
        saved = ctx.saved_tensors
        weights = saved[:nlin]
        inputs = saved[nlin : 2 * nlin]
        rest = saved[2 * nlin :]
        last = nlin - 1
        slopes, dh, deltas = rest[:last], rest[last : 2 * last], rest[2 * last :]
        r2 = 1.0 / math.sqrt(2.0)
        w_bar = [None] * nlin
        b_bar = [None] * nlin
        z_second = [None] * last  # the gradient pass's share of z̄_l
        # adjoint of the gradient pass, from the input up
        g_bar = grad_bar
        for idx in range(last):
            w_bar[idx] = deltas[idx].t() @ g_bar
            delta_bar = g_bar @ weights[idx].t()
            s = slopes[idx]
            # z̄ = (δ̄ ⊙ D) β s (1 − s), the slope's derivative, and D̄ = δ̄ ⊙ s
            z_second[idx] = fused.slope_adjoint_(delta_bar, s, dh[idx], beta)  # one pass
            if z_second[idx] is None:
                z_second[idx] = torch.addcmul(s, s, s, value=-1.0).mul_(delta_bar).mul_(dh[idx])
                z_second[idx].mul_(beta)
                delta_bar.mul_(s)
            d_bar = delta_bar
            nxt = idx + 1
            g_bar = torch.cat([d_bar, grad_bar], dim=-1).mul_(r2) if nxt in skip_in else d_bar
        w_bar[last] = g_bar.sum(0, keepdim=True)
        # adjoint of the forward pass, from the output down
        z_bar = (f_bar * scale)[:, None]
        u_bar = torch.zeros_like(grad_bar)
        for idx in range(last, -1, -1):
            w_bar[idx] = torch.addmm(w_bar[idx], z_bar.t(), inputs[idx])
            b_bar[idx] = z_bar.sum(0)
            # (N, 1) x (1, H) at the output: a broadcast product, not a matmul
            a_bar = z_bar * weights[idx] if idx == last else z_bar @ weights[idx]
            if idx in skip_in:
                width = weights[idx - 1].shape[0]
                u_bar.add_(a_bar[:, width:], alpha=r2)
                a_bar = a_bar[:, :width] * r2
            if idx == 0:
                u_bar.add_(a_bar)
                break
            z_bar = z_second[idx - 1].addcmul_(a_bar, slopes[idx - 1])
        x_bar = u_bar / scale
        params_bar = [t for pair in zip(w_bar, b_bar, strict=True) for t in pair]
        return (x_bar, None, None, None, None, *params_bar)
