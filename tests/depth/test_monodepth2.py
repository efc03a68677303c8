"""`monodepth2:DIR`: the encoder and decoder state dicts have the published module structure's
keys and shapes (torchvision ResNet-18 under `encoder.`, the decoder's `decoder.N` order), a
folder written in that format loads strictly, and a hand-built disparity gives the depth of
Monodepth2's convention (x5.4 for a stereo-trained model; relative otherwise)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dsnvo.core.errors import CheckpointError
from dsnvo.core.types import Frame
from dsnvo.depth.providers.monodepth2 import STEREO_SCALE, DepthDecoder, ResNet18Encoder, disp_to_depth
from dsnvo.depth.providers import make_provider

# keys and shapes of the published structure (torchvision resnet18 inside ResnetEncoder; the DepthDecoder
# ModuleList: upconv (4,0) (4,1) ... (0,1) as decoder.0..9, dispconv 0..3 as decoder.10..13)
ENCODER_KEYS = {
    "encoder.conv1.weight": (64, 3, 7, 7), "encoder.bn1.running_mean": (64,),
    "encoder.layer1.0.conv1.weight": (64, 64, 3, 3), "encoder.layer2.0.downsample.0.weight": (128, 64, 1, 1),
    "encoder.layer2.0.downsample.1.weight": (128,), "encoder.layer3.1.bn2.bias": (256,),
    "encoder.layer4.1.conv2.weight": (512, 512, 3, 3), "encoder.fc.weight": (1000, 512), "encoder.fc.bias": (1000,),
}
DECODER_KEYS = {
    "decoder.0.conv.conv.weight": (256, 512, 3, 3), "decoder.1.conv.conv.weight": (256, 512, 3, 3),
    "decoder.2.conv.conv.weight": (128, 256, 3, 3), "decoder.3.conv.conv.weight": (128, 256, 3, 3),
    "decoder.8.conv.conv.weight": (16, 32, 3, 3), "decoder.9.conv.conv.weight": (16, 16, 3, 3),
    "decoder.10.conv.weight": (1, 16, 3, 3), "decoder.13.conv.weight": (1, 128, 3, 3), "decoder.13.conv.bias": (1,),
}


def test_state_dict_structure_matches_the_published_one():
    enc, dec = ResNet18Encoder().state_dict(), DepthDecoder().state_dict()
    for k, shape in ENCODER_KEYS.items():
        assert tuple(enc[k].shape) == shape, k
    for k, shape in DECODER_KEYS.items():
        assert tuple(dec[k].shape) == shape, k
    assert len(enc) == 122  # resnet18: 20 convolutions / BN layers with their buffers, and fc
    assert len(dec) == 28 and max(int(k.split(".")[1]) for k in dec) == 13
    f = ResNet18Encoder().eval()(torch.rand(1, 3, 64, 128))
    assert [t.shape[1] for t in f] == [64, 64, 128, 256, 512] and f[-1].shape[-2:] == (2, 4)


def _folder(tmp_path, disp: float, stereo: bool):
    """A model folder in Monodepth2's format whose disparity is ``disp`` everywhere."""
    torch.manual_seed(0)
    enc, dec = ResNet18Encoder(), DepthDecoder()
    sd = dec.state_dict()
    sd["decoder.10.conv.weight"].zero_()
    sd["decoder.10.conv.bias"].fill_(float(np.log(disp / (1 - disp))))  # sigmoid^-1
    e = dict(enc.state_dict())
    e.update(height=64, width=192, use_stereo=stereo)
    torch.save(e, tmp_path / "encoder.pth")
    torch.save(sd, tmp_path / "depth.pth")
    return tmp_path


def test_hand_built_disparity_to_depth(tmp_path):
    frame = Frame(0, 0.0, np.full((120, 400), 90, np.uint8))
    d = 0.2
    want = 1.0 / (0.01 + (10.0 - 0.01) * d)  # min 0.1 m, max 100 m
    assert disp_to_depth(d) == pytest.approx(want)
    st = make_provider(f"monodepth2:{_folder(tmp_path, d, stereo=True)}")
    assert st.metric and st.size == (64, 192) and "stereo-trained" in st.notes[0]
    out = st.predict(frame, None).depth
    assert out.shape == (120, 400) and np.allclose(out, want * STEREO_SCALE, rtol=1e-4)
    (tmp_path / "m").mkdir()
    mono = make_provider(f"monodepth2:{_folder(tmp_path / 'm', d, stereo=False)}")
    assert not mono.metric and "scale unknown" in " ".join(mono.notes)
    assert np.allclose(mono.predict(frame, None).depth, want, rtol=1e-4)
    fixed = make_provider(f"monodepth2:{tmp_path / 'm'},scale=stereo")
    assert np.allclose(fixed.predict(frame, None).depth, want * STEREO_SCALE, rtol=1e-4)


def test_bad_folders(tmp_path):
    with pytest.raises(CheckpointError, match="encoder.pth not found"):
        make_provider(f"monodepth2:{tmp_path}")
    _folder(tmp_path, 0.3, True)
    sd = torch.load(tmp_path / "depth.pth")
    sd.pop("decoder.13.conv.bias")
    torch.save(sd, tmp_path / "depth.pth")
    with pytest.raises(CheckpointError, match="not a Monodepth2 ResNet-18 model"):
        make_provider(f"monodepth2:{tmp_path}")
