"""Reference DINOv2 ViT-S/14 forward through transformers, for comparisons with the Rust encoder:
loading a tinynav/Depth-Anything-style safetensors into `Dinov2Model`, the original position-
embedding recipe (scale_factor with +0.1), and torch's preprocessing (bilinear, antialias)."""
import torch
import torch.nn.functional as F
from safetensors.torch import load_file

MEAN = torch.tensor([0.485, 0.456, 0.406]).view(3, 1, 1)
STD = torch.tensor([0.229, 0.224, 0.225]).view(3, 1, 1)

# transformers 5 internal names -> names in the published checkpoints.
_RENAME = {
    "attention.q_proj.": "attention.attention.query.",
    "attention.k_proj.": "attention.attention.key.",
    "attention.v_proj.": "attention.attention.value.",
    "attention.o_proj.": "attention.output.dense.",
}


def original_interpolate(self, embeddings, height, width):
    n = int((self.position_embeddings.shape[1] - 1) ** 0.5)
    h0, w0 = height // 14, width // 14
    if embeddings.shape[1] - 1 == n * n and h0 == w0 == n:
        return self.position_embeddings
    cls = self.position_embeddings[:, :1]
    grid = self.position_embeddings[:, 1:].reshape(1, n, n, -1).permute(0, 3, 1, 2)
    grid = F.interpolate(grid.float(), scale_factor=((h0 + 0.1) / n, (w0 + 0.1) / n), mode="bicubic",
                         align_corners=False, antialias=False)
    return torch.cat((cls, grid.permute(0, 2, 3, 1).reshape(1, h0 * w0, -1)), dim=1)


def vits_model(weights_path: str):
    """A transformers Dinov2Model (ViT-S/14) with weights from a HF-layout safetensors file
    (`backbone.` prefix optional) and the original position-embedding recipe."""
    from transformers import Dinov2Config, Dinov2Model
    from transformers.models.dinov2 import modeling_dinov2

    cfg = Dinov2Config(hidden_size=384, num_hidden_layers=12, num_attention_heads=6, mlp_ratio=4,
                       hidden_act="gelu", layer_norm_eps=1e-6, image_size=518, patch_size=14,
                       layerscale_value=1.0, use_swiglu_ffn=False)
    model = Dinov2Model(cfg).eval()
    src = {k.removeprefix("backbone."): v for k, v in load_file(weights_path).items()}
    state = {}
    for k in model.state_dict():
        name = k
        for a, b in _RENAME.items():
            name = name.replace(a, b)
        state[k] = src[name].float()
    model.load_state_dict(state)
    modeling_dinov2.Dinov2Embeddings.interpolate_pos_encoding = original_interpolate
    return model


def preprocess(rgb_hwc_u8: torch.Tensor, h: int, w: int) -> torch.Tensor:
    x = F.interpolate(rgb_hwc_u8.permute(2, 0, 1)[None].float(), size=(h, w), mode="bilinear",
                      antialias=True, align_corners=False)[0]
    return (x / 255.0 - MEAN) / STD
