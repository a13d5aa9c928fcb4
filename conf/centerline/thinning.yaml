# Skeleton thinning -> pixel graph -> the rod's route (the paper's baseline: traversal longest). rodexp/plugins/centerline/thinning.py
defaults:
  - mask@mask: default            # conf/centerline/mask/default.yaml (segmentation; a mask input skips it)
  - route@route: default          # conf/centerline/route/default.yaml
  - plausibility@plausibility: default  # conf/centerline/plausibility/default.yaml
  - _self_
name: thinning
n_points: 50               # N, the paper experiment's value
min_mask_pixels: 20        # fewer rod pixels: ObservationError
order_from: left           # which end is first: left | right | top | bottom | point (markers first, else curve ends)
order_from_px: null        # [u, v] for order_from: point (e.g. gripper 0's approximate image position)
regularize: true           # drop back-and-forth steps of the ordered chain, light smoothing
min_loop_px: 50            # mask holes smaller than this are noise (filled / not counted as loops)
extend_ends: true          # move end points out to the rod tips
max_pixels: 2000           # unused by thinning (it works on the whole mask)
traversal: straight        # straight (the route: through crossings and gaps) | longest (the paper's longest path)
min_piece_px: 10.0         # skeleton pieces shorter than this are dropped (unless the only one)
smooth_px: 7               # moving average of the pixel path
