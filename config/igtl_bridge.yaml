# igtl_bridge parameters (docs/hardware.md); host and port come from guide.launch igtl_host/igtl_port.
# Checked at start (IgtlBridgeConfig): a wrong type, an unknown key or a value out of range stops
# the node with one line naming it.
image_matrix: probe            # probe: the IMAGE matrix is ImageToProbe (PlusServer EmbeddedTransformToFrame="Probe");
                               # reference: it is ImageToReference (the image plane's pose)
tracker_transform: ProbeToReference   # TRANSFORM device name of the probe pose (image_matrix: probe)
image_devices: []              # IMAGE device names taken as the B-mode stream; []: all
time_offset: 0.0               # s added to each image's timestamp (or use calculation_node's node/time_offset)
restamp: false                 # true: stamp on arrival (the sender's clock is not this computer's)
max_message_size: 67108864     # bytes; a larger body ends the connection (counted: oversize)
stall_timeout: 2.0             # s without a byte mid-message before it is dropped (counted: truncated)
reconnect_min: 0.1             # s, first reconnection delay; doubles up to reconnect_max
reconnect_max: 5.0
wait_for_node: calculation_node   # connect once it subscribes to us/image (a server streams at once); "": anyone
start_timeout: 30.0            # s to wait for wait_for_node, then connect anyway
send_guidance: true            # send TargetToReference (TRANSFORM), GuideNextAction (STRING), GuideMap (IMAGE) back
map_period: 5.0                # s between GuideMap labelmaps (0: never)
reference_to_map:              # map ← the sender's reference frame (make map z up, REP-103)
  translation: [0.0, 0.0, 0.0] # m
  rpy: [0.0, 0.0, 0.0]         # rad
