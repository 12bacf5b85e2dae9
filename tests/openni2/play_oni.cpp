// play_oni IN.oni
//
// Plays an .oni recording of the semlink synthetic device with repeat off and
// speed -1 (manual: the player hands out the next frame each time a reader
// waits for one, so frames come as fast as they are read and none is
// dropped), prints every frame's index, timestamp and first pixel, and checks
// every pixel against the synthetic pattern with k = getFrameIndex():
//   colour (x,y): r = (x + k) % 256, g = (y + 2k) % 256, b = (k * 10) % 256
//   depth  (x,y): 0 if (x + y) % 17 == 0, else 500 + 10k + x
// and the timestamp against (k - 1) * 33333 us (the recorder rebases the
// first frame to 0).  Exits 0 when both streams have frames, each delivers
// exactly getNumberOfFrames() frames and every frame matches; 1 otherwise.
//
// Set SEMLINK_ONI_LOG=1 to get OpenNI's own log on the console.
//
// Build: g++ -O2 -I/usr/include/openni2 play_oni.cpp -o play_oni -lOpenNI2 -lpthread

#include <OpenNI.h>

#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>

namespace {

const int kWaitTimeoutMs = 2000;

int fail(const char* what)
{
	std::fprintf(stderr, "play_oni: %s\n", what);
	const char* ext = openni::OpenNI::getExtendedError();
	if (ext != NULL && *ext != '\0')
	{
		std::fprintf(stderr, "play_oni: OpenNI: %s\n", ext);
	}
	return 1;
}

// Returns the number of mismatching pixels (prints the first one).
long checkColor(const openni::VideoFrameRef& f, int k)
{
	long bad = 0;
	const int w = f.getWidth(), h = f.getHeight(), stride = f.getStrideInBytes();
	const uint8_t* base = static_cast<const uint8_t*>(f.getData());
	for (int y = 0; y < h; ++y)
	{
		const openni::RGB888Pixel* row = reinterpret_cast<const openni::RGB888Pixel*>(base + (size_t)y * stride);
		for (int x = 0; x < w; ++x)
		{
			const int r = (x + k) % 256, g = (y + 2 * k) % 256, b = (k * 10) % 256;
			if (row[x].r != r || row[x].g != g || row[x].b != b)
			{
				if (bad == 0)
				{
					std::printf("    colour mismatch at (%d,%d): got (%d,%d,%d) want (%d,%d,%d)\n", x, y, row[x].r,
					            row[x].g, row[x].b, r, g, b);
				}
				++bad;
			}
		}
	}
	return bad;
}

long checkDepth(const openni::VideoFrameRef& f, int k)
{
	long bad = 0;
	const int w = f.getWidth(), h = f.getHeight(), stride = f.getStrideInBytes();
	const uint8_t* base = static_cast<const uint8_t*>(f.getData());
	for (int y = 0; y < h; ++y)
	{
		const openni::DepthPixel* row = reinterpret_cast<const openni::DepthPixel*>(base + (size_t)y * stride);
		for (int x = 0; x < w; ++x)
		{
			const int want = ((x + y) % 17 == 0) ? 0 : 500 + 10 * k + x;
			if (row[x] != want)
			{
				if (bad == 0)
				{
					std::printf("    depth mismatch at (%d,%d): got %d want %d\n", x, y, row[x], want);
				}
				++bad;
			}
		}
	}
	return bad;
}

struct StreamResult
{
	int expected = 0;
	int frames = 0;
	int firstIndex = -1, lastIndex = -1;
	unsigned long long firstTs = 0, lastTs = 0;
	int badFrames = 0;
	int indexGaps = 0;
};

// Checks one frame, updates the stream's result and prints one line.
void handleFrame(const openni::VideoFrameRef& f, bool isColor, StreamResult& res)
{
	const char* name = isColor ? "colour" : "depth";
	const int k = f.getFrameIndex();
	const unsigned long long ts = (unsigned long long)f.getTimestamp();
	if (res.frames == 0)
	{
		res.firstIndex = k;
		res.firstTs = ts;
	}
	else if (k != res.lastIndex + 1)
	{
		++res.indexGaps;
	}
	res.lastIndex = k;
	res.lastTs = ts;
	++res.frames;

	long bad = 0;
	if (f.getWidth() != 320 || f.getHeight() != 240 || f.getCroppingEnabled())
	{
		std::printf("    unexpected frame geometry %dx%d cropping=%d\n", f.getWidth(), f.getHeight(),
		            (int)f.getCroppingEnabled());
		bad = 1;
	}
	else if (isColor)
	{
		if (f.getVideoMode().getPixelFormat() != openni::PIXEL_FORMAT_RGB888)
		{
			std::printf("    unexpected colour pixel format %d\n", (int)f.getVideoMode().getPixelFormat());
			bad = 1;
		}
		else
		{
			bad = checkColor(f, k);
		}
	}
	else
	{
		if (f.getVideoMode().getPixelFormat() != openni::PIXEL_FORMAT_DEPTH_1_MM)
		{
			std::printf("    unexpected depth pixel format %d\n", (int)f.getVideoMode().getPixelFormat());
			bad = 1;
		}
		else
		{
			bad = checkDepth(f, k);
		}
	}
	// The recorder rebases time: the first recorded frame gets timestamp 0 and
	// later ones keep the driver's spacing, so ts = (k - 1) * 33333 us.
	const unsigned long long wantTs = (unsigned long long)(k - 1) * 33333ULL;
	if (ts != wantTs)
	{
		std::printf("    timestamp mismatch: got %llu want %llu\n", ts, wantTs);
		bad = 1;
	}
	if (bad != 0)
	{
		++res.badFrames;
	}

	if (isColor)
	{
		const openni::RGB888Pixel* p = static_cast<const openni::RGB888Pixel*>(f.getData());
		std::printf("  %-6s index %4d  ts %9llu us  pixel(0,0) = (%d,%d,%d)  %s\n", name, k, ts, p[0].r, p[0].g,
		            p[0].b, bad ? "MISMATCH" : "ok");
	}
	else
	{
		const openni::DepthPixel* p = static_cast<const openni::DepthPixel*>(f.getData());
		// (0,0) is always a hole in the pattern; also show (1,0).
		std::printf("  %-6s index %4d  ts %9llu us  depth(0,0) = %d  depth(1,0) = %d  %s\n", name, k, ts, p[0],
		            p[1], bad ? "MISMATCH" : "ok");
	}
}

int run(const char* path)
{
	openni::Device device;
	if (device.open(path) != openni::STATUS_OK)
	{
		return fail((std::string("cannot open ") + path).c_str());
	}
	openni::PlaybackControl* pc = device.getPlaybackControl();
	if (pc == NULL || !pc->isValid())
	{
		return fail("device has no playback control (not a file?)");
	}
	if (pc->setRepeatEnabled(false) != openni::STATUS_OK)
	{
		return fail("setRepeatEnabled(false) failed");
	}
	if (pc->setSpeed(-1.0f) != openni::STATUS_OK)
	{
		return fail("setSpeed(-1) failed");
	}

	openni::VideoStream color, depth;
	if (color.create(device, openni::SENSOR_COLOR) != openni::STATUS_OK)
	{
		return fail("file has no colour stream");
	}
	if (depth.create(device, openni::SENSOR_DEPTH) != openni::STATUS_OK)
	{
		return fail("file has no depth stream");
	}

	StreamResult cr, dr;
	cr.expected = pc->getNumberOfFrames(color);
	dr.expected = pc->getNumberOfFrames(depth);
	std::printf("%s: getNumberOfFrames colour=%d depth=%d\n", path, cr.expected, dr.expected);

	// Both streams started, read alternately.  At speed -1 (manual) the
	// player releases one frame per poke, and waitForAnyStream only pokes when
	// neither stream has a frame waiting, so no frame is overwritten unread.
	// (A created-but-not-started stream would swallow its frames and stall
	// the wait, so both are started.)
	if (color.start() != openni::STATUS_OK)
	{
		return fail("cannot start colour stream");
	}
	if (depth.start() != openni::STATUS_OK)
	{
		return fail("cannot start depth stream");
	}
	for (int i = 0; i < 2; ++i)
	{
		openni::VideoStream& s = i == 0 ? color : depth;
		const openni::VideoMode mode = s.getVideoMode();
		std::printf("%s: %dx%d @ %d fps, pixel format %d\n", i == 0 ? "colour" : "depth", mode.getResolutionX(),
		            mode.getResolutionY(), mode.getFps(), (int)mode.getPixelFormat());
	}

	openni::VideoStream* streams[2] = {&color, &depth};
	StreamResult* results[2] = {&cr, &dr};
	openni::VideoFrameRef f;
	while (cr.frames < cr.expected || dr.frames < dr.expected)
	{
		int which = -1;
		if (openni::OpenNI::waitForAnyStream(streams, 2, &which, kWaitTimeoutMs) != openni::STATUS_OK)
		{
			std::printf("timed out after %d ms waiting for frames (colour %d/%d, depth %d/%d)\n", kWaitTimeoutMs,
			            cr.frames, cr.expected, dr.frames, dr.expected);
			break;
		}
		if (streams[which]->readFrame(&f) != openni::STATUS_OK)
		{
			return fail("readFrame failed");
		}
		handleFrame(f, which == 0, *results[which]);
	}
	color.stop();
	depth.stop();

	bool ok = true;
	const StreamResult* rs[2] = {&cr, &dr};
	const char* names[2] = {"colour", "depth"};
	for (int i = 0; i < 2; ++i)
	{
		const StreamResult& r = *rs[i];
		std::printf("summary %s: %d/%d frames, index %d..%d, ts %llu..%llu us, %d index gap(s), %d bad frame(s)\n",
		            names[i], r.frames, r.expected, r.firstIndex, r.lastIndex, r.firstTs, r.lastTs, r.indexGaps,
		            r.badFrames);
		if (r.expected <= 0 || r.frames != r.expected || r.badFrames != 0)
		{
			ok = false;
		}
	}
	std::printf("summary: colour and depth frame counts %s\n", cr.frames == dr.frames ? "equal" : "DIFFER");
	std::printf("%s\n", ok ? "PASS: every frame matches the synthetic pattern" : "FAIL");
	return ok ? 0 : 1;
}

}  // namespace

int main(int argc, char** argv)
{
	if (argc != 2)
	{
		std::fprintf(stderr, "usage: %s IN.oni\n", argv[0]);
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
	int rc = run(argv[1]);
	openni::OpenNI::shutdown();
	return rc;
}
