# The rod's route: skeleton graph, self-crossings walked through by minimal bending, gaps
# bridged where the two ends line up (rodexp/plugins/centerline/route.py, RouteConfig; its
# module docstring says what each limit does). Lengths in rod widths w, angles in radians.
# Comments only: the values are RouteConfig's defaults (rodexp.plugins.centerline.route).

# downsample_width_px: skeleton on the mask downsampled by floor(w / 4.5) (1 to max_downsample)
# downsample_min_width_px: once downsampled (f >= 2), by floor(w / 4.0): the rod stays >= 4 px wide
# spur_w: free branches shorter than 1.5 w at a junction are thinning spurs
# max_width_ratio: branches wider than 1.8 x the skeleton's median width are clutter
# min_width_ratio: ... and thinner than 0.5 x (0: keep every width)
# merge_w: junctions joined by a branch shorter than 3.5 w are one crossing
# overlap_w: a shared stub between two Y junctions (a shallow crossing) up to 15 w
# overlap_turn_rad: Y: both other branches within 46 deg of the stub's direction
# trim_w: skeleton within 1 w of a crossing is replaced by the connector
# tangent_w: branch and gap-end directions fitted over 2 w
# unpaired_cost: leaving a port unpaired at a crossing (theta^2 units) ...
# unpaired_len_w: ... times min(1, length / 4 w) for a short free stub
# max_pair_cost: pairs bending more (two turns of 57 deg) are never made
# ambiguous_cost: a second pairing within this of the best: paired as in the previous frame when clearly nearer
# bridge_gaps: join pieces across gaps (occluders, a cable on top)
# max_gap_w: gap limits: length <= 30 w ...
# max_gap_frac: ... and <= 0.7 x the visible length of the two pieces
# max_gap_turn_rad: each end's tangent within 92 deg of the gap chord (less atan(w / D))
# gap_length_cost: bridge cost: theta_a^2 + theta_b^2 + 0.05 D / w
# gap_unpaired_cost: an end left unbridged, in the matching of a group of ends
# max_gap_curvature_w: turning over the gap <= gap_turn_slack_rad + D x 0.5 / w
# overlap_end_w: ends within 1.5 w side by side (a sliver beside a cut end) ...
# overlap_end_turn_rad: ... within 29 deg of one direction: a bridge candidate
# marker_reach_w: an end within 6 w of a marker (pointing at it) is the rod's end
# min_piece_w: pieces shorter than 2 w are never the route nor bridged
# splice: pieces left over spliced into the route (a loop whose crossing is hidden)
# splice_max_gap_w: each of the two splice bridges <= 30 w ...
# splice_min_w: ... only pieces >= 8 w long
# splice_turn_rad: ... each bridge end within 46 deg of its chord (plain bridges: 92 deg)
# min_component_frac: mask pieces >= 1 % of the largest are kept for the route
