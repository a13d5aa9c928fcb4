# 1-D self-organising map on the rod's pixels (the paper's method), started on the rod's route. rodexp/plugins/centerline/som.py
# Defaults: SOMConfig (rodexp.plugins.centerline.som), the one source;
# `rodexp centerline=som --cfg job` prints the composed values.
defaults:
  - /schema/centerline/som@_here_
  - mask@mask: default            # conf/centerline/mask/default.yaml (segmentation; a mask input skips it)
  - route@route: default          # conf/centerline/route/default.yaml
  - plausibility@plausibility: default  # conf/centerline/plausibility/default.yaml
  - _self_

# n_points: N, the paper experiment's value
# min_mask_pixels: fewer rod pixels: ObservationError
# order_from: which end is first: left | right | top | bottom | point (markers first, else curve ends)
# order_from_px: [u, v] for order_from: point (e.g. gripper 0's approximate image position)
# regularize: drop back-and-forth steps of the ordered chain, light smoothing
# min_loop_px: mask holes smaller than this are noise (filled / not counted as loops)
# extend_ends: move end points out to the rod tips
# max_pixels: stride subsample of the mask's pixels
# n_nodes: 0 = max(n_points, rod length / node_spacing_px)
# node_spacing_px: n_nodes = 0 only (0 = always n_points nodes)
# iterations: batch-SOM iterations from a cold start (the MST start is close)
# sigma_start: neighbourhood width schedule (chain index units), geometric decay
# init: route (nodes start on the rod's route, in its order) | auto (mst; the route if the mask has loops) | mst | line
# tracking: warm start from the previous frame's map
# backend: numpy (vectorised batch SOM) | minisom (the paper's toolbox; slow)
# search_window: route start: a pixel's node searched within +-3 of its last one
# guess_min_nodes: route start with more nodes: the first search starts at each pixel's node along the route (else all distances)
# pixels_per_node: route start: at least 12 of the rod's pixels per node (subsample)
# learning_rate: minisom only
