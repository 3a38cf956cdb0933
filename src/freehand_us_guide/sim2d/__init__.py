"""The thesis's 2D studies (Chapter 3): a straight-beam world and a 1D-ultrasound world in which
the greedy next-best-pose search (Algorithm 1, on the planner's eq. 3.1 scoring rules) steers a
point sensor on the top edge around an obstacle, and the blind spot it cannot reach."""
