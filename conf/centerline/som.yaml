# 1-D self-organising map on the rod's pixels (the paper's method), started on the rod's route. rodexp/plugins/centerline/som.py
defaults:
  - mask@mask: default            # conf/centerline/mask/default.yaml (segmentation; a mask input skips it)
  - route@route: default          # conf/centerline/route/default.yaml
  - plausibility@plausibility: default  # conf/centerline/plausibility/default.yaml
  - _self_
name: som
n_points: 50               # N, the paper experiment's value
min_mask_pixels: 20        # fewer rod pixels: ObservationError
order_from: left           # which end is first: left | right | top | bottom | point (markers first, else curve ends)
order_from_px: null        # [u, v] for order_from: point (e.g. gripper 0's approximate image position)
regularize: true           # drop back-and-forth steps of the ordered chain, light smoothing
min_loop_px: 50            # mask holes smaller than this are noise (filled / not counted as loops)
extend_ends: true          # move end points out to the rod tips
max_pixels: 600            # stride subsample of the mask's pixels
n_nodes: 0                 # 0 = max(n_points, rod length / node_spacing_px)
node_spacing_px: 20.0      # n_nodes = 0 only (0 = always n_points nodes)
iterations: 5              # batch-SOM iterations from a cold start (the MST start is close)
sigma_start: 1.5           # neighbourhood width schedule (chain index units), geometric decay
sigma_end: 0.5
init: route                # route (nodes start on the rod's route, in its order) | auto (mst; the route if the mask has loops) | mst | line
tracking: false            # warm start from the previous frame's map
tracking_iterations: 3
backend: numpy             # numpy (vectorised batch SOM) | minisom (the paper's toolbox; slow)
search_window: 3           # route start: a pixel's node searched within +-3 of its last one
pixels_per_node: 12        # route start: at least 12 of the rod's pixels per node (subsample)
minisom_iterations: 3000
learning_rate: 0.5         # minisom only
seed: 0
