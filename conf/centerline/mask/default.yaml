# Segmentation of a BGR frame into the rod mask (rodexp/plugins/centerline/mask.py, MaskConfig);
# a mask input skips it. Shared by every extractor (conf/centerline/{som,kmeans,thinning}.yaml).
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
