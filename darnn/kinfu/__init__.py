"""KinectFusion in PyTorch with per-voxel class probabilities (the paper's mapping half)."""
from .fusion import KinectFusion, KinFuConfig
from .icp import ICPConfig, track
from .raycast import ModelMaps, raycast
from .sparse import MapFullError, SparseTSDFVolume
from .volume import TSDFVolume, VolumeConfig

__all__ = ["KinectFusion", "KinFuConfig", "ICPConfig", "track", "ModelMaps", "raycast", "TSDFVolume", "VolumeConfig",
           "SparseTSDFVolume", "MapFullError"]
