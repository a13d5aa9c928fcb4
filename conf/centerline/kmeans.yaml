# k-means clustering of the rod's pixels ("CL" in the paper). rodexp/plugins/centerline/kmeans.py
defaults:
  - mask@mask: default            # conf/centerline/mask/default.yaml (segmentation; a mask input skips it)
  - route@route: default          # conf/centerline/route/default.yaml
  - plausibility@plausibility: default  # conf/centerline/plausibility/default.yaml
  - _self_
name: kmeans
n_points: 50               # N, the paper experiment's value
min_mask_pixels: 20        # fewer rod pixels: ObservationError
order_from: left           # which end is first: left | right | top | bottom | point (markers first, else curve ends)
order_from_px: null        # [u, v] for order_from: point (e.g. gripper 0's approximate image position)
regularize: true           # drop back-and-forth steps of the ordered chain, light smoothing
min_loop_px: 50            # mask holes smaller than this are noise (filled / not counted as loops)
extend_ends: true          # move end points out to the rod tips
max_pixels: 800            # stride subsample of the mask's pixels
n_clusters: 0              # 0 = max(n_points, route length / cluster_spacing_px)
cluster_spacing_px: 20.0   # init route and n_clusters 0 only
init: route                # route (centres start on the rod's route, keep its order) | spread (MST chain) | k-means++
max_iter: 10               # Lloyd iterations (the spread init is close already)
tol: 0.001
backend: numpy             # numpy (vectorised Lloyd, same algorithm) | sklearn (sklearn.cluster.KMeans)
search_window: 3           # route init: a pixel's centre searched within +-3 of its last one
pixels_per_node: 12        # route start: at least 12 of the rod's pixels per node (subsample)
minibatch: false           # sklearn only: MiniBatchKMeans instead of KMeans
seed: 0
