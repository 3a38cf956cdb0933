# video_source parameters (docs/hardware.md); the device comes from guide.launch video_device.
# Checked at start (VideoSourceConfig): a wrong type, an unknown key or a value out of range stops
# the node with one line naming it.
crop: []                       # [x, y, width, height] whole pixels of the screen holding the B-mode image; []: all
spacing_u: 0.0                 # m per pixel along columns; 0: config/probe.yaml's
spacing_v: 0.0                 # m per pixel along rows (measure on the depth scale); 0: probe.yaml's
time_offset: 0.0               # s added to the capture time (a grabber's latency: negative)
rate: 0.0                      # video files: frames per second (0: the file's)
loop: false                    # video files: start again at the end
open_timeout: 0.0              # s to keep trying to open the device before giving up; 0: keep trying
