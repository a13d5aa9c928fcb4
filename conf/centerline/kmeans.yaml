# k-means clustering of the rod's pixels ("CL" in the paper). rodexp/plugins/centerline/kmeans.py
# Defaults: KMeansConfig (rodexp.plugins.centerline.kmeans), the one source;
# `rodexp centerline=kmeans --cfg job` prints the composed values.
defaults:
  - /schema/centerline/kmeans@_here_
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
# n_clusters: 0 = max(n_points, route length / cluster_spacing_px)
# cluster_spacing_px: init route and n_clusters 0 only
# init: route (centres start on the rod's route, keep its order) | spread (MST chain) | k-means++
# max_iter: Lloyd iterations (the spread init is close already)
# route_max_iter: Lloyd iterations from the route start (init: route; the centres start on the rod)
# backend: numpy (vectorised Lloyd, same algorithm) | sklearn (sklearn.cluster.KMeans)
# search_window: route init: a pixel's centre searched within +-3 of its last one
# guess_min_nodes: route init with more centres: the first search starts at each pixel's centre along the route (else all distances)
# pixels_per_node: route start: at least 12 of the rod's pixels per node (subsample)
# minibatch: sklearn only: MiniBatchKMeans instead of KMeans
