# Skeleton thinning -> pixel graph -> the rod's route (the paper's baseline: traversal longest). rodexp/plugins/centerline/thinning.py
defaults:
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
mask:                      # segmentation (rodexp/plugins/centerline/mask.py); a mask input skips it
  rod: dark                # dark (rod darker than the background) | bright | hsv
  threshold_mode: adaptive # adaptive (local mean of V - adaptive_c) | otsu (in the ROI) | fixed
  threshold: 128           # fixed only (HSV value V)
  adaptive_block_px: 51    # odd
  adaptive_c: 30.0
  value_limit: 140         # adaptive: also V <= 140 (dark) / >= 140 (bright); 0 or 255 = off
  rod_hsv_low: [0, 0, 0]   # rod: hsv only (OpenCV ranges H 0-180, S, V 0-255)
  rod_hsv_high: [180, 255, 90]
  exclude_red: true        # marker (red) pixels are never rod pixels
  open_kernel_px: 3        # morphological opening (0 = none)
  marker_hue_max: 10       # red = hue <= 10 or >= 170, S >= 100, V >= 60
  marker_hue_min: 170
  marker_sat_min: 100
  marker_val_min: 60
  min_marker_area_px: 8
  marker_downsample: 4     # markers are searched on a 4x subsampled frame (markers >= ~8 px across)
  roi: true                # crop to the markers' box grown by the margins (regrown if the rod leaves it)
  roi_margin_px: 40
  roi_margin_rel: 0.25     # x marker distance
  components: auto         # auto (near the markers, else the largest) | largest | all
  min_component_frac: 0.25 # other components >= this x the largest kept one are kept too
  min_component_px: 5
  marker_reach_px: 25.0
  min_width_frac: 0.6      # near-marker components thinner than 0.6 x the rod are dropped
