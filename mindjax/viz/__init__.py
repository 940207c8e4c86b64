"""Pictures: top-down house maps with paths, strips and GIFs of egocentric frames, mental images, curves,
the map navigator's map."""

from mindjax.viz.curves import plot_fewshot, plot_learning_curves
from mindjax.viz.frames import save_frame_strip, save_gif, to_uint8
from mindjax.viz.mapview import map_episode_gif, map_frames, map_panels, map_raster
from mindjax.viz.mental import episode_gif_with_inset, future_frames, inset_frames, mental_image_grid
from mindjax.viz.topdown import plot_episode_paths, plot_topdown

__all__ = ["episode_gif_with_inset", "future_frames", "inset_frames", "map_episode_gif", "map_frames", "map_panels",
           "map_raster", "mental_image_grid", "plot_episode_paths", "plot_fewshot", "plot_learning_curves", "plot_topdown",
           "save_frame_strip", "save_gif", "to_uint8"]
