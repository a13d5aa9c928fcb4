# The rod's route: skeleton graph, self-crossings walked through by minimal bending, gaps
# bridged where the two ends line up (rodexp/plugins/centerline/route.py, RouteConfig; its
# module docstring says what each limit does). Lengths in rod widths w, angles in radians.
downsample_width_px: 4.5     # skeleton on the mask downsampled by floor(w / 4.5) (1 to max_downsample)
max_downsample: 4
spur_w: 1.5                  # free branches shorter than 1.5 w at a junction are thinning spurs
max_width_ratio: 1.8         # branches wider than 1.8 x the skeleton's median width are clutter
min_width_ratio: 0.5         # ... and thinner than 0.5 x (0: keep every width)
merge_w: 3.5                 # junctions joined by a branch shorter than 3.5 w are one crossing
overlap_w: 15.0              # a shared stub between two Y junctions (a shallow crossing) up to 15 w
overlap_turn_rad: 0.8        # Y: both other branches within 46 deg of the stub's direction
trim_w: 1.0                  # skeleton within 1 w of a crossing is replaced by the connector
tangent_w: 2.0               # branch and gap-end directions fitted over 2 w
unpaired_cost: 2.5           # leaving a port unpaired at a crossing (theta^2 units) ...
unpaired_len_w: 4.0          # ... times min(1, length / 4 w) for a short free stub
max_pair_cost: 2.0           # pairs bending more (two turns of 57 deg) are never made
ambiguous_cost: 1.0          # a second pairing within this of the best: paired as in the previous frame when clearly nearer
bridge_gaps: true            # join pieces across gaps (occluders, a cable on top)
max_gap_w: 30.0              # gap limits: length <= 30 w ...
max_gap_frac: 0.7            # ... and <= 0.7 x the visible length of the two pieces
max_gap_turn_rad: 1.6        # each end's tangent within 92 deg of the gap chord (less atan(w / D))
gap_length_cost: 0.05        # bridge cost: theta_a^2 + theta_b^2 + 0.05 D / w
gap_unpaired_cost: 1.5       # an end left unbridged, in the matching of a group of ends
max_gap_curvature_w: 0.5     # turning over the gap <= gap_turn_slack_rad + D x 0.5 / w
gap_turn_slack_rad: 0.35
overlap_end_w: 1.5           # ends within 1.5 w side by side (a sliver beside a cut end) ...
overlap_end_turn_rad: 0.5    # ... within 29 deg of one direction: a bridge candidate
marker_reach_w: 6.0          # an end within 6 w of a marker (pointing at it) is the rod's end
min_piece_w: 2.0             # pieces shorter than 2 w are never the route nor bridged
splice: true                 # pieces left over spliced into the route (a loop whose crossing is hidden)
splice_max_gap_w: 30.0       # each of the two splice bridges <= 30 w ...
splice_min_w: 8.0            # ... only pieces >= 8 w long
splice_turn_rad: 0.8         # ... each bridge end within 46 deg of its chord (plain bridges: 92 deg)
min_component_frac: 0.01     # mask pieces >= 1 % of the largest are kept for the route
