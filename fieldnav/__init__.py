"""fieldnav: field trials of a learning spiking-wavefront navigation system on a Jackal."""

__version__ = "0.1.0"
