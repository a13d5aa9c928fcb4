# Segmentation of a BGR frame into the rod mask (rodexp/plugins/centerline/mask.py, MaskConfig);
# a mask input skips it. Shared by every extractor (conf/centerline/{som,kmeans,thinning}.yaml).
# Comments only: the values are MaskConfig's defaults (rodexp.plugins.centerline.mask).

# rod: dark (rod darker than the background) | bright | hsv
# threshold_mode: adaptive (local mean of V - adaptive_c) | otsu (in the ROI) | fixed
# threshold: fixed only (HSV value V)
# adaptive_block_px: odd
# value_limit: adaptive: also V <= 140 (dark) / >= 140 (bright); 0 or 255 = off
# rod_hsv_low: rod: hsv only (OpenCV ranges H 0-180, S, V 0-255)
# exclude_red: marker (red) pixels are never rod pixels
# open_kernel_px: morphological opening (0 = none)
# marker_hue_max: red = hue <= 10 or >= 170, S >= 100, V >= 60
# marker_downsample: markers are searched on a 4x subsampled frame (markers >= ~8 px across)
# roi: crop to the markers' box grown by the margins (regrown if the rod leaves it)
# roi_margin_rel: x marker distance
# components: auto (near the markers, else the largest) | largest | all
# min_component_frac: other components >= this x the largest kept one are kept too
# min_width_frac: near-marker components thinner than 0.6 x the rod are dropped
