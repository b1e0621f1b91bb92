"""Where a synthesizer's generalized force error comes from, at s̄ = 20 m (camera at 0 m):
the learned force û, the exact u*, and û − u* split into the pixels within
``quality.CAR_MARGIN`` of either car ("car") and the rest ("off car"), in newtons, every 6 m
from 4 to 76 m; then the same with the flow zeroed off the car after training ("flow only on
the car": what the network asks for from the car alone).

python docs/ablation/force_split.py [CHECKPOINT]   (default: the shipped synthesizer)
"""

import sys

import jax
import jax.numpy as jnp
import numpy as np

import jaxpix as jp
from jaxpix.control import PAPER_GAIN, ErrorKind, error_image, force_error
from jaxpix.quality import car_footprint
from jaxpix.renderer import draw_leader, render_background
from jaxpix.synthesizer import warp

synth = jp.load_synthesizer(sys.argv[1] if len(sys.argv) > 1 else None)
size = synth.config.size
cam = jp.Camera(width=size, height=size)
fmax = float(jp.CarFollowing().force_max)
s_grid = jnp.arange(4.0, 76.01, 6.0)
SBAR, S0 = 20.0, 40.0


@jax.jit
def run(street, leader):
    bg = render_background(cam, street, 0.0)
    y, sil = jax.vmap(lambda s: draw_leader(cam, leader, s, bg))(s_grid)
    ybar, sil_bar = draw_leader(cam, leader, SBAR, bg)
    on_car = car_footprint(sil, sil_bar[None])[..., None]
    force = lambda e: force_error(fmax, PAPER_GAIN, e, axis=(1, 2, 3))  # noqa: E731
    e_star = error_image(ErrorKind.GENERALIZED, ybar[None], y, bg[None])
    out = {"u*": force(e_star)}
    for label, keep in (("", None), (", flow only on the car", on_car)):
        views = []
        for sb in (SBAR, S0):
            flow = synth.flow(y, jnp.full(y.shape[0], sb))
            if keep is not None:
                flow = jnp.where(keep, flow, 0.0)
            views.append(jax.vmap(lambda i, f: warp(i, f, synth.config.grid))(y, flow))
        e_hat = error_image(ErrorKind.GENERALIZED, views[0], y, views[1])
        d = e_hat - e_star
        out["û" + label] = force(e_hat)
        if keep is None:
            out["û − u*, car"] = force(jnp.where(on_car, d, 0.0))
            out["û − u*, off car"] = force(jnp.where(on_car, 0.0, d))
    return out


print(f"checkpoint: {sys.argv[1] if len(sys.argv) > 1 else 'shipped'}; s̄ = {SBAR:g} m\n")
for street, colour in (("downtown", "red"), ("harbour", "red"), ("campus", "blue"),
                       ("dusk", "white")):  # fmt: skip
    res = {k: np.asarray(v) for k, v in run(jp.get_street(street), jp.get_leader(colour)).items()}
    print(f"{street}/{colour}\n\n| s (m) | " + " | ".join(f"{s:.0f}" for s in s_grid) + " |")
    print("|---|" + "---|" * len(s_grid))
    for k, v in res.items():
        print(f"| {k} | " + " | ".join(f"{x:.0f}" for x in v) + " |")
    print()
