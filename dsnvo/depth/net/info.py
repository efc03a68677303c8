"""``dsnvo depth info``: parameter counts of our DSNs against the paper's Table tab:nets.

Our counts versus the paper (decoder width = the table's "Features" column):

=================  =====  ===========  =======  =====
encoder            width  ours         paper    ratio
=================  =====  ===========  =======  =====
grasp              256    2.77 M       3 M      0.92
model1             256    3.66 M       3 M      1.22
model2             256    6.52 M       6 M      1.09
model3             256    12.62 M      12 M     1.05
mobilenetv2-050    128    2.65 M       2 M      1.33
mobilenetv2-050    256    5.44 M       5 M      1.09
mobilenetv2-140    256    10.50 M      10 M     1.05
mobilenetv2-140    512    20.02 M      20 M     1.00
densenet121        256    11.77 M      12 M     0.98
=================  =====  ===========  =======  =====

Why they differ: the paper gives sizes rounded to whole millions and does not
publish the decoder's exact layer widths, so our decoder (``dsnvo.depth.net.dsn``:
two upconv+concat+conv stages, Dense ASPP with W/2 bottleneck and W/4 growth,
three halving upconv stages) is one reasonable reading. The decoder dominates the
small encoders: Model 1 (1.16 M encoder, paper t = 1 M) and MobileNetV2-50
(0.69 M encoder) carry a ~2.5 M / ~2 M decoder, hence the 1.22 and 1.33 ratios;
for the larger encoders the encoder dominates and we are within 10 %. The tests
(``tests/depth/test_network.py``) pin every total and the encoder-only counts of
Models 1-3 exactly, with the paper's figures beside them.

``height``/``width`` only affect the printed feature-map sizes: parameter counts
do not depend on the input size.
"""

from __future__ import annotations

from dsnvo.core.errors import ConfigError

from .dsn import build_dsn, count_parameters
from .encoders import ENCODERS, PAPER_ENCODER_PARAMS


def depth_info_rows(encoder: str = "all", decoder_width: int | None = None) -> list[dict]:
    """One row per (encoder, width): our parameter counts and the paper's."""
    names = list(ENCODERS) if encoder == "all" else [encoder]
    rows = []
    for name in names:
        if name not in ENCODERS:
            raise ConfigError(f"unknown encoder {name!r}; valid: all, {', '.join(ENCODERS)}")
        spec = ENCODERS[name]
        widths = [decoder_width] if decoder_width else sorted(spec.paper_params)
        for w in widths:
            model = build_dsn(name, w)
            ours = count_parameters(model)
            enc = count_parameters(model.encoder)
            paper = spec.paper_params.get(w)
            rows.append(
                {
                    "encoder": name,
                    "label": spec.label,
                    "decoder_width": w,
                    "params": ours,
                    "encoder_params": enc,
                    "paper_params": paper,
                    "paper_encoder_params": PAPER_ENCODER_PARAMS.get(name),
                    "ratio": ours / paper if paper else None,
                    "channels": model.encoder.channels,
                }
            )
    return rows


def format_depth_info(encoder: str = "all", decoder_width: int | None = None, height: int = 352, width: int = 704) -> str:
    """Table: encoder, decoder width, our params, paper params, ratio (see module docstring)."""
    if height % 32 or width % 32:
        raise ConfigError(f"--height/--width must be multiples of 32, got {height}x{width}")
    rows = depth_info_rows(encoder, decoder_width)
    out = [
        f"DSN parameter counts (input {width}x{height}, bottleneck {width // 32}x{height // 32}); paper = Table tab:nets",
        f"{'encoder':<17} {'width':>5} {'ours':>10} {'encoder':>10} {'paper':>8} {'ratio':>6}",
    ]
    for r in rows:
        paper = f"{r['paper_params'] / 1e6:.0f} M" if r["paper_params"] else "-"
        ratio = f"{r['ratio']:.2f}" if r["ratio"] else "-"
        out.append(
            f"{r['encoder']:<17} {r['decoder_width']:>5} {r['params'] / 1e6:>8.2f} M {r['encoder_params'] / 1e6:>8.2f} M "
            f"{paper:>8} {ratio:>6}"
        )
    out.append("ratio = ours / paper; the paper rounds to whole millions (see dsnvo.depth.net.info docstring for differences)")
    return "\n".join(out)
