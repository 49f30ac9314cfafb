"""``darnn-bench run`` presets: every size and schedule choice of an experiment, recorded with its results."""
from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace

from scenegen.errors import UserError

PRESET_NAMES = ("smoke", "cpu", "paper", "rgbd-scenes", "paper-rgbd-scenes")


@dataclass
class Preset:
    name: str
    width: int  # image size rendered and trained at (a dataset of another size is resampled to it)
    height: int
    scenes: int  # rendered when the data folder is missing; the protocol's 50/50 train/test split by scene
    frames: int  # per rendered scene
    vgg_width: float  # VGG channel multiplier (1.0 = VGG16)
    dim: int  # embedding / recurrent state size
    iterations: dict = field(default_factory=dict)  # per model: fcn, fcn8s, darnn, gru
    lr: float = 1e-4
    lrs: dict = field(default_factory=dict)  # per-model lr where it differs from ``lr``
    backbone: str | None = None  # VGG16 weights every stream starts from (darnn.models.backbone), None: scratch
    val_every: int = 0  # validation curve: mean IoU on the val split every this many iterations (0: none)
    # validation videos: rendered with the dataset (splits.val, instances of their own), or, on a dataset
    # without a val split (a real layout), the last this many training videos held out of training
    val_scenes: int = 3
    # Where DA-RNN and GRU-RNN start: "backbone" (the VGG16 above, like the FCN: the paper) or "fcn" (the
    # trained FCN of the same input and seed, then ``iterations`` of fine-tuning at ``lr_for``: a variant)
    recurrent_start: str = "backbone"
    clip_lengths: dict = field(default_factory=dict)  # frames per training clip, per recurrent model (default TrainConfig's)
    # With recurrent_start "fcn": DA-RNN also trained the paper's way on these inputs, as an ablation
    paper_start_inputs: tuple[str, ...] = ()
    paper_start_iterations: int = 0
    paper_start_lr: float = 1e-3
    # With recurrent_start "backbone": DA-RNN also fine-tuned from the trained FCN on these inputs, as an ablation
    fcn_start_inputs: tuple[str, ...] = ()
    fcn_start_iterations: int = 0
    fcn_start_lr: float = 1e-4
    # GRU-RNN's ConvGRU (darnn.train.TrainConfig gru_*): input scale, start, update-gate bias
    gru_scale: float = 1.0
    gru_start: str = "default"
    gru_update_bias: float = 0.0
    class_weight_power: float = 0.0  # class-balanced loss (darnn.train.TrainConfig); 0: the paper's plain cross-entropy
    class_weight_powers: dict = field(default_factory=dict)  # per input where it differs from ``class_weight_power``
    lr_step_fraction: float = 0.75  # lr x 0.1 after this fraction of the iterations (the paper: 30k of 40k)
    checkpoint_every: int = 1000
    jitter: bool = True
    test_scenes: int | None = None  # evaluate on the first N test scenes (None: all)
    mapping_scenes: int = 1  # test videos fused for the 3D point table
    voxel_size: float = 0.005
    volume_dims: tuple[int, int, int] = (256, 256, 256)
    truncation: float = 0.04  # metres (PROTOCOL.md)
    # the map: sparse (blocks where the surface is; on the cpu preset's 30 test videos the same Table 4 as the
    # dense box to 0.1 point, docs/results.md "Label fusion and the map at the cpu preset") or dense (a box of
    # volume_dims: the presets for a GPU and for RGB-D Scenes, where the two were not compared)
    volume: str = "sparse"
    # the map's box holds the scene's extent (its labelled cloud, or its meshes): voxels no smaller than
    # voxel_size but large enough for volume_dims to hold it, truncation at least 3 voxels (rooms)
    volume_fit: bool = False
    frame_step: int = 1  # every this many-th frame of each video (30 frames/s Kinect video is redundant)
    render_missing: bool = True  # render the dataset (scenes x frames) when --data does not exist; else an error
    mapping_folds: int | None = None  # Table 4's folds; None: by protocol (2 on RGB-D Scenes, as the paper)
    points_method: str | None = None  # Table 4's point labels (darnn.system.PointsConfig); None: by protocol
    bayes_ablation: bool = True  # Table 4 also with the Bayesian label fusion (dataset poses): "gt+bayes"
    label_every_ablation: tuple[int, ...] = (2, 4)  # Table 4 also labelling every K-th frame only: "gt+every2", ...
    noise_model: str = "kinect-v1"  # --experiment noise: the sensor model of the noisy twin (scenegen.noise)
    noise_kinfu_scenes: int = 2  # --experiment noise: test videos KinectFusion maps on clean and noisy depth
    runtime_frames: int = 10  # frames timed for the runtime table's inference rows

    def to_dict(self) -> dict:
        return asdict(self)

    def lr_for(self, model: str) -> float:
        return self.lrs.get(model, self.lr)

    def class_weight_power_for(self, inp: str) -> float:
        return self.class_weight_powers.get(inp, self.class_weight_power)

    def with_class_weight_power(self, power: float) -> Preset:
        """This preset with one class-weight power on every input (``darnn-bench run --class-weight-power``)."""
        return replace(self, class_weight_power=power, class_weight_powers={})

    def gru_config(self) -> dict:
        return {"gru_scale": self.gru_scale, "gru_start": self.gru_start, "gru_update_bias": self.gru_update_bias}

    def starts_from_fcn(self, model: str) -> bool:
        """Whether this preset starts ``model`` from the trained FCN of its input."""
        return self.recurrent_start == "fcn" and model in ("darnn", "gru")

    def start_ablation(self, model: str, inp: str) -> str | None:
        """The other start DA-RNN on ``inp`` is also trained from, as an ablation: "backbone" (the paper's,
        beside a preset that fine-tunes the FCN), "fcn" (beside one that starts from VGG16), or None."""
        if model != "darnn":
            return None
        if self.recurrent_start == "fcn" and inp in self.paper_start_inputs and self.paper_start_iterations > 0:
            return "backbone"
        if self.recurrent_start == "backbone" and inp in self.fcn_start_inputs and self.fcn_start_iterations > 0:
            return "fcn"
        return None

    def clip_length_for(self, model: str) -> int:
        from darnn.train import TrainConfig  # its default is the one default (imported here: presets stay light)

        return self.clip_lengths.get(model, TrainConfig.clip_length)


PRESETS = {
    # seconds: for the tests; the cpu preset's starts (DA-RNN from the backbone, the FCN start as an ablation)
    "smoke": Preset("smoke", 64, 48, scenes=4, frames=6, vgg_width=0.125, dim=16,
                    iterations={"fcn": 12, "fcn8s": 12, "darnn": 6, "gru": 6}, lr=0.02, checkpoint_every=5,
                    val_every=6, val_scenes=1, clip_lengths={"darnn": 2, "gru": 2},
                    fcn_start_inputs=("depth",), fcn_start_iterations=4, fcn_start_lr=0.02,
                    gru_scale=20.0, gru_start="identity",
                    jitter=False, mapping_scenes=1, voxel_size=0.01, volume_dims=(128, 128, 128), runtime_frames=3),
    # `--input depth` within 45 minutes on 2 CPU cores (data rendered, FCN and DA-RNN trained and evaluated,
    # the ablations); how each number was chosen, on the val split's 12 videos: docs/results.md "The cpu
    # preset" and "The paper's start, on the val split". DA-RNN and GRU-RNN start from VGG16 as in the
    # paper, on 2-frame clips (1500 iterations at 1e-3: on val DA-RNN Depth FCN + 3.0 [+2.1, +4.2], where 3-frame
    # clips for 1000 iterations, the same compute, gave +0.6 [-0.9, +2.4]); DA-RNN fine-tuned from the trained
    # FCN (150 iterations at 1e-4, the preset's default until then) is trained on depth as an ablation.
    # FCN 3000 and DA-RNN 2250 iterations since issue 29's val runs (bf16, which the val runs showed to
    # train as fp32 does, +0.4 [-0.1, +1.0] and +0.2 [-0.6, +0.9]): FCN Depth +1.7 [+1.3, +2.2] over 2000,
    # DA-RNN Depth +2.4 [+1.9, +3.1] over 1500; 3000 DA-RNN iterations add +0.9 [+0.4, +1.5] more for 42%
    # more of its time, left out for the 3-hour budget of --input all --experiment all. FCN-8s keeps the
    # FCN's iterations, GRU-RNN DA-RNN's (not measured on val).
    "cpu": Preset("cpu", 160, 120, scenes=120, frames=12, vgg_width=1.0, dim=64,
                  iterations={"fcn": 3000, "fcn8s": 3000, "darnn": 2250, "gru": 2250}, lr=1e-3,
                  # FCN-8s at 1e-3 did not learn (its random 4096-wide fc6/fc7 start with logits near 100);
                  # at 1e-4 it does (docs/results.md "FCN-8s at this preset")
                  lrs={"fcn8s": 1e-4}, backbone="hed", clip_lengths={"darnn": 2, "gru": 2},
                  fcn_start_inputs=("depth",), fcn_start_iterations=150, fcn_start_lr=1e-4,
                  # GRU-RNN's ConvGRU starts as DA-RNN's DA-RU does, a running mean of the associated embeddings
                  # (z = 1/2, candidate = input), reading the embedding / 20 so that tanh does not saturate; at
                  # PyTorch's init, behind the trained FCN, it started at chance (docs/results.md "GRU-RNN at
                  # this preset")
                  gru_scale=20.0, gru_start="identity", gru_update_bias=0.0,
                  # cross-entropy weighted (median freq / freq)^0.5: +3.3 FCN RGB, +2.6 FCN Depth on one seed
                  # (docs/results.md "A class-balanced loss"); a variant of the paper's plain loss. RGB-D at
                  # ^1.0: +1.5 FCN, +1.8 DA-RNN and Table 4's recall 82.4 -> 87.6, where ^1.0 costs FCN RGB 1.2
                  # and FCN Depth 3.3 points (docs/results.md "One power per input")
                  class_weight_power=0.5, class_weight_powers={"rgbd": 1.0},
                  # Table 4 fuses the 30 test videos Table 3 scores (on 8, its recall's 95% interval was 11 points
                  # wide); the val split of 12 videos the starts were chosen on
                  val_every=250, val_scenes=12, checkpoint_every=125, test_scenes=30, mapping_scenes=30,
                  voxel_size=0.005, volume_dims=(256, 256, 256)),
    # RGB-D Scenes v2 (the paper's real data, Tables 1, 2, 4) on a CPU: 640x480 Kinect video read at 160x120,
    # every 5th frame (6 frames/s; KinectFusion tracks the frames between), the cpu preset's networks; a map
    # box that holds a room (dims 256^3 fitted to the scene's cloud: a 6 m room gets ~2.6 cm voxels, a
    # table-top ~6 mm). The schedule is the cpu preset's as its twin run had it (FCN 2000, DA-RNN 1500
    # iterations), chosen on ShapeNet Scene renders, not on this data.
    "rgbd-scenes": Preset("rgbd-scenes", 160, 120, scenes=14, frames=0, vgg_width=1.0, dim=64,
                          iterations={"fcn": 2000, "fcn8s": 2000, "darnn": 1500, "gru": 1500}, lr=1e-3,
                          lrs={"fcn8s": 1e-4}, backbone="hed", clip_lengths={"darnn": 2, "gru": 2},
                          gru_scale=20.0, gru_start="identity", class_weight_power=0.5,
                          class_weight_powers={"rgbd": 1.0}, val_every=250, val_scenes=2, checkpoint_every=125,
                          mapping_scenes=7, voxel_size=0.005, volume_dims=(256, 256, 256), volume_fit=True,
                          volume="dense", frame_step=5, render_missing=False),
    # the same at the paper's size and schedule, for a GPU: every frame, the authors' 6 x 6 x 7 m box on
    # voxels of 1.37 cm (7 m / 512)
    "paper-rgbd-scenes": Preset("paper-rgbd-scenes", 640, 480, scenes=14, frames=0, vgg_width=1.0, dim=64,
                                iterations={"fcn": 40000, "fcn8s": 40000, "darnn": 40000, "gru": 40000}, lr=1e-4,
                                backbone="hed", val_every=2000, val_scenes=2, checkpoint_every=1000, mapping_scenes=7,
                                voxel_size=7.0 / 512, volume_dims=(440, 440, 512), volume="dense",
                                runtime_frames=100, render_missing=False),
    # the paper's settings (PROTOCOL.md), for a GPU
    "paper": Preset("paper", 640, 480, scenes=100, frames=100, vgg_width=1.0, dim=64,
                    iterations={"fcn": 40000, "fcn8s": 40000, "darnn": 40000, "gru": 40000}, lr=1e-4, backbone="hed",
                    val_every=2000, val_scenes=5,
                    checkpoint_every=1000, mapping_scenes=50, voxel_size=0.005, volume_dims=(256, 256, 256),
                    volume="dense", runtime_frames=100),
}


def class_weights_text(p: dict) -> str:
    """How a preset (as recorded: ``Preset.to_dict``) weights its loss, e.g. ``** 0.5, rgbd ** 1``; '' for the
    paper's plain cross-entropy on every input."""
    base, per = p.get("class_weight_power") or 0.0, p.get("class_weight_powers") or {}
    others = [f"{inp} ** {v:g}" for inp, v in per.items() if v != base]
    return ", ".join(([f"** {base:g}"] if base else []) + others)


def get_preset(name: str | None, device_type: str) -> Preset:
    """The named preset; None picks by device: paper on CUDA, cpu otherwise."""
    if name is None:
        name = "paper" if device_type == "cuda" else "cpu"
    if name not in PRESETS:
        raise UserError(f"unknown --preset {name!r}; expected one of {', '.join(PRESET_NAMES)}")
    return PRESETS[name]
