"""toothseg: label every triangle of a dental scan as gingiva or one FDI-numbered tooth."""

__version__ = "0.1.0"
