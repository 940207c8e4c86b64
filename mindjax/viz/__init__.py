"""Pictures: top-down house maps with paths, strips and GIFs of egocentric frames."""

from mindjax.viz.frames import save_frame_strip, save_gif, to_uint8
from mindjax.viz.topdown import plot_topdown

__all__ = ["plot_topdown", "save_frame_strip", "save_gif", "to_uint8"]
