# Progress of a guided scan session.

# Phases (session.Phase in the core; test_conversions keeps them equal).
string INITIAL=INITIAL
string GUIDING=GUIDING
string BLURRED=BLURRED
string DONE=DONE
# Why calculation_node rejected an input: the names in drop_reasons (README, "Inputs the node rejects").
string BAD_ENCODING=bad_encoding
string BAD_SIZE=bad_size
string EMPTY_IMAGE=empty_image
string BAD_FRAME=bad_frame
string BAD_STAMP=bad_stamp
string FUTURE_STAMP=future_stamp
string OUT_OF_ORDER=out_of_order
string NO_TF=no_tf
string TF_GAP=tf_gap
string BAD_TRANSFORM=bad_transform
string STALE_TRANSFORM=stale_transform
string POSE_OUTSIDE=pose_outside
string NO_CONTACT=no_contact
string QUEUE_FULL=queue_full
string STALE_CONFIRM=stale_confirm

std_msgs/Header header
string phase                    # INITIAL, GUIDING, BLURRED, DONE
float64 coverage                # known voxels / all voxels of the region of interest, in [0, 1]
uint32 voxels_unknown
uint32 voxels_background
uint32 voxels_inclusion
uint32 voxels_obstacle
uint32 voxels_blurred           # known voxels whose boundary was seen only at grazing incidence
uint32 voxels_weak              # known voxels seen only under the noise floor, with echoes from below
uint32 images_registered
time last_image_stamp            # stamp of the last registered image
uint32 paths_suggested
uint32 paths_completed
string[] drop_reasons           # why inputs were rejected ...
uint32[] drop_counts            # ... and how many of each
float64 last_planning_time      # seconds spent on the last next-path decision
float64 latency_median          # s from an image's stamp to its registration, median of the last 1000
float64 latency_p99             # s, 99th percentile of the same
uint32 current_path_id
float64 current_path_progress   # fraction of the current path's poses reached, in [0, 1]
string next_action              # the current suggestion in words
float64 path_expected_duration  # s of operator time the current path is expected to take (operator_time); 0: none
float64 remaining_coverage      # share of the RoI's voxels unknown and still achievable past the obstacles found, at the last plan (NaN: none yet)
string stop_reason              # why the guided phase ended; empty while it goes on
string speed_warning            # while consecutive image planes lie more than a voxel apart: slow down; else empty
string session_dir              # where the session's state and recording are kept
string resumed_from             # state file this run continued from; empty for a fresh session
