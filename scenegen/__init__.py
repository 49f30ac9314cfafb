"""scenegen: synthetic RGB-D table-top scenes in the ShapeNet Scene protocol of DA-RNN."""
__version__ = "0.1.0"
