# Pioneer 3-AT class skid-steer platform (SPEC §1), metres. Used by the simulator; a recorded run log
# carries its own robot geometry in run.yaml.
wheel_radius: 0.105
track_inner_half: 0.15   # L/2 of eq. 3.10: centre line to the inner edge of a wheel track
wheel_width: 0.10        # W_r
wheelbase: 0.27
