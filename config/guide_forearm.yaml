# calculation_node parameters for config/phantom_forearm.yaml: config/guide.yaml's values (every
# key left out takes its default, which equals guide.yaml's) except the planner's workspace and
# the skin estimate, which the planner uses. The arm's skin falls away to its sides (38.7° steep
# at x = ±25 mm, vertical at ±40 mm), so the probe face centre stays within the 50 mm square on
# top of it.
#   roslaunch freehand_us_guide guide.launch phantom:=$(rospack find freehand_us_guide)/config/phantom_forearm.yaml \
#       guide_config:=$(rospack find freehand_us_guide)/config/guide_forearm.yaml
#   rosrun freehand_us_guide evaluate --phantoms config/phantom_forearm.yaml --guide-config config/guide_forearm.yaml
planner:
  workspace_size: 0.05
skin:
  estimate: true
