"""Conditioning: CLIP per-frame embeddings, video / point-map latents, added time ids."""

from __future__ import annotations

import pytest
import torch
from diffusers.pipelines.stable_video_diffusion.pipeline_stable_video_diffusion import (
    _resize_with_antialiasing,
)
from transformers import CLIPImageProcessor

from gcrafter.models import PointMapVAE, load_svd_vae
from gcrafter.models.conditioning import (
    ClipFrameEncoder,
    added_time_ids,
    encode_point_map,
    encode_video_latents,
)
from gcrafter.models.tiny import TINY_PMAP_VAE, unet_config
from gcrafter.models.unet import UNetSpatioTemporalConditionModelVid2vid
from tests.unet_fixtures import TINY_SVD, one_thread

pytestmark = pytest.mark.usefixtures(one_thread.__name__)


def test_added_time_ids_released_values():
    unet = UNetSpatioTemporalConditionModelVid2vid(**unet_config(8))
    ids = added_time_ids(3, unet)
    assert ids.shape == (3, 3)
    torch.testing.assert_close(ids, torch.tensor([[7.0, 127.0, 0.02]] * 3))  # fps 7 as is, no fps - 1
    bad = UNetSpatioTemporalConditionModelVid2vid(**{**unet_config(8), "projection_class_embeddings_input_dim": 40})
    with pytest.raises(ValueError, match="add_embedding expects"):
        added_time_ids(1, bad)


def test_clip_preprocessing_is_the_processor(tmp_path):
    torch.manual_seed(0)
    clip = ClipFrameEncoder.tiny(TINY_SVD["tiny_image_encoder"])
    frames = torch.rand(3, 3, 40, 72) * 2 - 1  # [-1, 1], any size
    ours = clip.preprocess(frames)
    x = (_resize_with_antialiasing(frames, (224, 224)) + 1) / 2
    ref = CLIPImageProcessor()(images=x, do_normalize=True, do_center_crop=False, do_resize=False, do_rescale=False,
                               return_tensors="pt").pixel_values
    torch.testing.assert_close(ours, ref, rtol=1e-5, atol=1e-5)
    emb = clip(frames, chunk_size=2)
    assert emb.shape == (3, 32)
    torch.testing.assert_close(emb, clip.image_encoder(pixel_values=ref).image_embeds, rtol=1e-4, atol=1e-5)
    # save in SVD's layout and load back
    clip.save_pretrained(tmp_path / "svd")
    assert (tmp_path / "svd" / "image_encoder" / "config.json").is_file()
    assert (tmp_path / "svd" / "feature_extractor" / "preprocessor_config.json").is_file()
    again = ClipFrameEncoder.from_svd_dir(tmp_path / "svd")
    torch.testing.assert_close(again(frames), emb)
    with pytest.raises(FileNotFoundError, match="image_encoder/config.json"):
        ClipFrameEncoder.from_svd_dir(tmp_path / "nothing")


def test_video_and_point_map_latents():
    torch.manual_seed(0)
    svd = load_svd_vae(tiny_config=TINY_SVD["tiny_vae"]).eval()
    pmap = PointMapVAE(**TINY_PMAP_VAE).eval()
    with torch.no_grad():
        pmap.encoder.conv_out.weight.normal_(0, 0.05)
    video = torch.rand(3, 3, 16, 32) * 2 - 1
    lat = encode_video_latents(svd, video, chunk_size=2)
    with torch.no_grad():
        ref = svd.encode(video).latent_dist.mode()
    torch.testing.assert_close(lat, ref, rtol=1e-5, atol=1e-6)  # the mode, NOT scaled
    x = torch.randn(3, 4, 16, 32)
    disp = torch.rand(3, 16, 32) * 2 - 1
    z = encode_point_map(pmap, svd, x, disp, chunk_size=2)
    with torch.no_grad():
        dist = svd.encode(disp[:, None].repeat(1, 3, 1, 1)).latent_dist
        want = pmap.encode(x, dist).mode() * svd.config.scaling_factor
    torch.testing.assert_close(z, want, rtol=1e-5, atol=1e-6)
    assert z.shape == (3, 4, 8, 16)
