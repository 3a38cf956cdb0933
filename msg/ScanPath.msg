# A scan the operator is asked to perform: a sequence of probe poses in the map frame.
uint8 INITIAL=0   # initial coverage sweeps over the region of interest
uint8 LINEAR=1    # translate the probe along its elevation axis
uint8 FAN=2       # tilt the probe about its contact line
uint8 REFINE=3    # re-aim at blurred voxels along their surface normal

std_msgs/Header header          # frame_id = map frame
uint32 id                       # increases with every suggested path
uint8 kind
geometry_msgs/Pose[] poses      # probe frame poses, in order of execution
geometry_msgs/Pose anchor       # the best pose the sweep is built around
float64 expected_gain           # predicted number of newly known voxels
string description              # the next action in words, for the operator
