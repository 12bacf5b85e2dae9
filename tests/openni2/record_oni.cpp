// record_oni OUT.oni N
//
// Records N frames of colour and N frames of depth from the semlink synthetic
// OpenNI2 device (tests/openni2/synthetic_driver.cpp) into OUT.oni, lossless.
//
// The recorder is started before the streams, so the recording begins with
// the driver's frame 1; the driver is told (private device property) to stop
// after frame N, so the file holds exactly N frames of each stream.
//
// Set SEMLINK_ONI_LOG=1 to get OpenNI's own log on the console.
//
// Build: g++ -O2 -I/usr/include/openni2 record_oni.cpp -o record_oni -lOpenNI2 -lpthread

#include <OpenNI.h>

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>
#include <thread>

namespace {

// Must match synthetic_driver.cpp.
const int SEMLINK_PROP_MAX_FRAMES = 0x53454d01;
const char* const kPreferredUri = "semlink://synthetic";
const int kWaitTimeoutMs = 3000;

int fail(const char* what)
{
	std::fprintf(stderr, "record_oni: %s\n", what);
	const char* ext = openni::OpenNI::getExtendedError();
	if (ext != NULL && *ext != '\0')
	{
		std::fprintf(stderr, "record_oni: OpenNI: %s\n", ext);
	}
	return 1;
}

bool startsWith(const char* s, const char* prefix)
{
	return std::strncmp(s, prefix, std::strlen(prefix)) == 0;
}

int run(const char* outPath, int n)
{
	openni::Device device;
	openni::VideoStream color, depth;
	openni::Recorder recorder;

	openni::Array<openni::DeviceInfo> devices;
	openni::OpenNI::enumerateDevices(&devices);
	std::string uri;
	for (int i = 0; i < devices.getSize(); ++i)
	{
		const char* u = devices[i].getUri();
		if (std::strcmp(u, kPreferredUri) == 0)
		{
			uri = u;
			break;
		}
		if (uri.empty() && startsWith(u, "semlink://"))
		{
			uri = u;
		}
	}
	if (uri.empty())
	{
		std::fprintf(stderr, "record_oni: no semlink:// device among %d OpenNI device(s):\n", devices.getSize());
		for (int i = 0; i < devices.getSize(); ++i)
		{
			std::fprintf(stderr, "  %s (%s)\n", devices[i].getUri(), devices[i].getName());
		}
		std::fprintf(stderr,
		             "record_oni: is libSemlinkSynthetic.so.0 installed in "
		             "/usr/lib/x86_64-linux-gnu/OpenNI2/Drivers? (see make-oni.sh)\n");
		return 1;
	}

	if (device.open(uri.c_str()) != openni::STATUS_OK)
	{
		return fail(("cannot open device " + uri).c_str());
	}

	if (device.setProperty<int>(SEMLINK_PROP_MAX_FRAMES, n) != openni::STATUS_OK)
	{
		std::fprintf(stderr, "record_oni: warning: device ignores the frame limit; "
		                     "stream frame counts may differ slightly\n");
	}

	if (color.create(device, openni::SENSOR_COLOR) != openni::STATUS_OK)
	{
		return fail("cannot create colour stream");
	}
	if (depth.create(device, openni::SENSOR_DEPTH) != openni::STATUS_OK)
	{
		return fail("cannot create depth stream");
	}

	if (recorder.create(outPath) != openni::STATUS_OK)
	{
		return fail((std::string("cannot create recorder for ") + outPath).c_str());
	}
	if (recorder.attach(color, false) != openni::STATUS_OK)
	{
		return fail("cannot attach colour stream to recorder");
	}
	if (recorder.attach(depth, false) != openni::STATUS_OK)
	{
		return fail("cannot attach depth stream to recorder");
	}
	if (recorder.start() != openni::STATUS_OK)
	{
		return fail("cannot start recorder");
	}
	// The recorder accepts frames only once its own thread has handled the
	// start message; give it a moment so frame 1 is not dropped.
	std::this_thread::sleep_for(std::chrono::milliseconds(200));

	if (color.start() != openni::STATUS_OK)
	{
		return fail("cannot start colour stream");
	}
	if (depth.start() != openni::STATUS_OK)
	{
		return fail("cannot start depth stream");
	}

	openni::VideoStream* streams[2] = {&color, &depth};
	const char* names[2] = {"colour", "depth"};
	int seen[2] = {0, 0};
	int lastIndex[2] = {0, 0};
	openni::VideoFrameRef frame;
	while (seen[0] < n || seen[1] < n)
	{
		int which = -1;
		if (openni::OpenNI::waitForAnyStream(streams, 2, &which, kWaitTimeoutMs) != openni::STATUS_OK)
		{
			std::fprintf(stderr, "record_oni: timed out after %d ms waiting for frames (colour %d, depth %d of %d)\n",
			             kWaitTimeoutMs, seen[0], seen[1], n);
			return fail("no frames");
		}
		if (streams[which]->readFrame(&frame) != openni::STATUS_OK)
		{
			return fail("readFrame failed");
		}
		if (frame.getFrameIndex() != lastIndex[which] + 1)
		{
			std::fprintf(stderr, "record_oni: warning: %s frame index jumped from %d to %d\n", names[which],
			             lastIndex[which], frame.getFrameIndex());
		}
		lastIndex[which] = frame.getFrameIndex();
		++seen[which];
	}
	// Frame N of each stream has been handed to the recorder (it gets a frame
	// before the application does); let the recorder thread catch up.
	std::this_thread::sleep_for(std::chrono::milliseconds(200));

	recorder.stop();
	recorder.destroy();  // detaches streams: writes frame counts and seek tables
	color.stop();
	depth.stop();
	color.destroy();
	depth.destroy();
	device.close();

	std::printf("record_oni: wrote %s from %s (colour frames 1..%d, depth frames 1..%d)\n", outPath, uri.c_str(),
	            lastIndex[0], lastIndex[1]);
	return 0;
}

}  // namespace

int main(int argc, char** argv)
{
	if (argc != 3)
	{
		std::fprintf(stderr, "usage: %s OUT.oni N\n", argv[0]);
		return 2;
	}
	char* end = NULL;
	long n = std::strtol(argv[2], &end, 10);
	if (end == argv[2] || *end != '\0' || n < 1 || n > 6400)
	{
		std::fprintf(stderr, "record_oni: N must be an integer in 1..6400, got '%s'\n", argv[2]);
		return 2;
	}

	const char* log = std::getenv("SEMLINK_ONI_LOG");
	if (log != NULL && *log != '\0' && std::strcmp(log, "0") != 0)
	{
		openni::OpenNI::setLogConsoleOutput(true);
		openni::OpenNI::setLogMinSeverity(0);
	}

	if (openni::OpenNI::initialize() != openni::STATUS_OK)
	{
		return fail("OpenNI initialization failed");
	}
	int rc = run(argv[1], (int)n);
	openni::OpenNI::shutdown();
	return rc;
}
