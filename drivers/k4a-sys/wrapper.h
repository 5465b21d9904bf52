// Everything holorig uses from the Azure Kinect SDK (or Orbbec's K4A wrapper, the same API).
#include <k4a/k4a.h>
#include <k4a/k4atypes.h>
#include <k4arecord/record.h>
#include <k4arecord/playback.h>
