"""The networks of the paper's Tables 1 and 3."""
from .darnn import RecurrentFCN
from .fcn import FCN, FCN8s
from .recurrent import DARU, ConvGRU
from .vgg import VGGFeatures

__all__ = ["FCN", "FCN8s", "RecurrentFCN", "DARU", "ConvGRU", "VGGFeatures"]
