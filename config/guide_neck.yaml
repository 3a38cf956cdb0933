# calculation_node parameters for config/phantom_neck.yaml: config/guide.yaml's values (every key
# left out takes its default, which equals guide.yaml's) except the skin estimate, which the
# planner uses on this curved skin.
#   rosrun freehand_us_guide evaluate --phantoms config/phantom_neck.yaml --guide-config config/guide_neck.yaml
skin:
  estimate: true
