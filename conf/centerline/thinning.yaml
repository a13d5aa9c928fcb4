# Skeleton thinning -> pixel graph -> the rod's route (the paper's baseline: traversal longest). rodexp/plugins/centerline/thinning.py
# Defaults: ThinningConfig (rodexp.plugins.centerline.thinning), the one source;
# `rodexp centerline=thinning --cfg job` prints the composed values.
defaults:
  - /schema/centerline/thinning@_here_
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
# max_pixels: unused by thinning (it works on the whole mask)
# traversal: straight (the route: through crossings and gaps) | longest (the paper's longest path)
# min_piece_px: skeleton pieces shorter than this are dropped (unless the only one)
# smooth_px: moving average of the pixel path
