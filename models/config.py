"""Model configurations: one frozen dataclass per model, every field commented.

Defaults are the paper's numbers (Lu, Yoon, Feng; supplementary tables). A config is saved as JSON
beside the safetensors weights, so a checkpoint says exactly how to rebuild its model.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass


@dataclass(frozen=True)
class RQVAEConfig:
    """Stage 1: motion (B, F, P) -> latents (B, T, latent_dim), T = F / 4 -> D codes per slot."""

    num_joints: int = 21          # SMPL-X body joints 1..21 (poses[:, 3:66])
    pose_dim: int = 126           # features per frame: num_joints * 6 (6D rotations)
    window_frames: int = 64       # F: frames per training window (3.2 s at 20 fps)
    hidden: tuple[int, ...] = (64, 128, 256)  # conv widths: input level, after 1st and 2nd downsampling
    res_blocks: int = 2           # ResNet blocks per resolution level in the encoder (paper: 2)
    attn_blocks: int = 3          # attention blocks at the lowest resolution (paper encoder: 3)
    latent_dim: int = 64          # p: dimension of a latent vector / code
    codebook_size: int = 256      # N: codes in the shared codebook (1024 for large corpora)
    depth: int = 4                # D: residual quantization depth (1 = plain VQ)
    beta: float = 0.25            # weight of the commitment loss
    ema_decay: float = 0.99       # EMA decay of codebook statistics
    dead_code_threshold: float = 1.0  # a code whose EMA count falls below this is reset
    dropout: float = 0.0          # dropout inside ResNet blocks (paper: 0.0)

    @property
    def downsample(self) -> int:
        """s: temporal reduction factor (two stride-2 levels -> 4 frames per token slot)."""
        return 2 ** (len(self.hidden) - 1)


@dataclass(frozen=True)
class PriorConfig:
    """Stage 2: speech condition + previous codes -> next code, over (T slots) x (D depths)."""

    codebook_size: int = 256      # N: must equal the RQ-VAE's
    depth: int = 4                # D: must equal the RQ-VAE's
    slots: int = 16               # T: token slots per window (F / s)
    frames: int = 64              # F: condition frames per window (20 fps)
    sample_rate: int = 16000      # audio sample rate fed to the waveform encoder
    audio_features: int = 32      # per-frame output of the raw-waveform encoder
    prosody: tuple[str, ...] = ()  # prosody tracks beside it (models/prosody.py: "rms", "onset"); () = paper
    prosody_features: int = 16    # per-frame output of the prosody projection (when prosody is set)
    vocab_size: int = 4040        # rows of the word embedding (set from the vocabulary at training)
    word_dim: int = 300           # FastText vector size
    tcn_channels: int = 300       # width of the TCN temporal blocks
    tcn_blocks: int = 8           # TCN temporal blocks (dilations 1, 2, 4, ...)
    tcn_kernel: int = 2           # TCN kernel size
    text_features: int = 32       # per-frame output of the text encoder
    width: int = 256              # transformer width (temporal and depth)
    heads: int = 8                # attention heads
    temporal_layers: int = 8      # self-attention blocks of the temporal (spatial) transformer
    depth_layers: int = 4         # self-attention blocks of the depth transformer
    dropout: float = 0.1          # attention / residual / TCN dropout
    cond_dropout: float = 0.0     # training: share of windows whose condition is replaced by a learned
                                  # "no speech" one, so sampling can use classifier-free guidance (> 0)
    word_dropout: float = 0.0     # training: share of words heard as <unk> (each word whole), so the prior
                                  # learns to gesture on a word it does not know, as on most new speech
    tempo_augment: float = 1.0    # training: each window is read at a random tempo in [1/x, x] (log-uniform),
                                  # audio, words and motion stretched together; 1 = off
    word_starts: bool = False     # the text encoder also hears where each word starts (a 0/1 channel): new
                                  # speech is half unknown words, and between two <unk> the ids show no start
    aligned_condition: bool = False  # add to each slot's temporal input the condition of its own frames: a direct
                                  # "speech here -> motion here" path beside the prefix; False = the paper
    energy_coupling: float = 0.0  # training: weight of the auxiliary objective that the expected motion energy
                                  # follows the speech's loudness (core/training/energy_coupling.py); 0 = off
    energy_smoothing: int = 1     # slots the loudness target of that objective is averaged over (centred)
    mismatch_weight: float = 0.0  # training: weight of the hinge that a window's motion be likelier under its own
                                  # speech than under another window's (core/training/mismatch.py); 0 = off
    mismatch_margin: float = 0.3  # that hinge's margin, nats per token
    heard_level_db: float = 0.0   # sampling: each recording is scaled so its speech level (core/generation/
                                  # speech_gain.py, speech_level_db) is this many dBFS before the prior hears
                                  # it, as the prior reacts to loudness; 0 = as recorded. Training reads
                                  # its corpus as recorded.
    speakers: tuple[str, ...] = ()  # speaker (style) names, one embedding row each, added to the condition
                                  # (set from the corpus at training); () = none (models before speakers)

    @property
    def condition_features(self) -> int:
        return self.audio_features + (self.prosody_features if self.prosody else 0) + self.text_features


@dataclass(frozen=True)
class FGDConfig:
    """Feature autoencoder for the Frechet Gesture Distance (Yoon et al. 2020 style)."""

    pose_dim: int = 126           # input features per frame
    window_frames: int = 64       # frames per segment (the same windows as the models)
    hidden: int = 128             # conv width
    feature_dim: int = 32         # size of the embedding the distance is computed on


CONFIG_TYPES = {cls.__name__: cls for cls in (RQVAEConfig, PriorConfig, FGDConfig)}


def config_to_dict(cfg) -> dict:
    d = dataclasses.asdict(cfg)
    d["__type__"] = type(cfg).__name__
    return d


def config_from_dict(d: dict):
    d = dict(d)
    cls = CONFIG_TYPES[d.pop("__type__")]
    names = {f.name: f for f in dataclasses.fields(cls)}
    kwargs = {}
    for k, v in d.items():
        if k in names:
            kwargs[k] = tuple(v) if isinstance(v, list) else v
    return cls(**kwargs)
