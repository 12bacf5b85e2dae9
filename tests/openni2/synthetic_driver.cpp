// semlink synthetic OpenNI2 driver.
//
// Exposes one device, URI "semlink://synthetic", with a COLOR sensor
// (RGB888) and a DEPTH sensor (DEPTH_1_MM), both 320x240 @ 30 fps, which
// produce a deterministic test pattern.  Unlike OpenNI2's built-in Dummy
// device it supports the CROPPING property (reported as disabled), which the
// OniFile player needs, so recordings made from it play back with frames.
//
// Pattern, for frame index k (k = OniFrame::frameIndex, 1 for the first frame
// a stream delivers after start()):
//   colour (x,y): r = (x + k) % 256, g = (y + 2k) % 256, b = (k * 10) % 256
//   depth  (x,y): 0 if (x + y) % 17 == 0, else 500 + 10k + x  (millimetres)
//   timestamp   : k * 33333 microseconds
// The depth formula is exact for k <= 6400 (values stay below MAX_VALUE).
//
// Private device property SEMLINK_PROP_MAX_FRAMES (int, default 0 = no
// limit): when > 0 every stream stops producing frames after frame index N,
// so a recording can hold exactly N frames of each stream.
//
// Set SEMLINK_SYNTH_DEBUG=1 to log property traffic on stderr.
//
// Build (see make-oni.sh):
//   g++ -O2 -shared -fPIC -I/usr/include/openni2 synthetic_driver.cpp -o libSemlinkSynthetic.so.0 -lpthread
// Install as /usr/lib/x86_64-linux-gnu/OpenNI2/Drivers/libSemlinkSynthetic.so.0

#include <atomic>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <mutex>
#include <new>
#include <thread>

// OniDriverAPI.h's ONI_EXPORT_DRIVER uses XnLib's allocation macros, which
// Debian's libopenni2-dev does not ship.
#ifndef XN_NEW
#define XN_NEW(type, ...) new (std::nothrow) type(__VA_ARGS__)
#endif
#ifndef XN_DELETE
#define XN_DELETE(p) delete (p)
#endif

#include <OniCAPI.h>
#include <Driver/OniDriverAPI.h>

namespace {

const char* const kUri = "semlink://synthetic";
const char* const kVendor = "semlink";
const char* const kName = "semlink synthetic";
const int kWidth = 320;
const int kHeight = 240;
const int kFps = 30;
const uint64_t kFramePeriodUs = 33333;
const float kHorizontalFov = 1.0225f;  // Xtion / PS1080 depth values
const float kVerticalFov = 0.7963f;
const int kMaxDepth = 65534;  // must exceed every generated depth value (16z codec)

// Private device property: stop each stream after this many frames (0 = never).
const int SEMLINK_PROP_MAX_FRAMES = 0x53454d01;

bool debugEnabled()
{
	static const bool enabled = [] {
		const char* v = std::getenv("SEMLINK_SYNTH_DEBUG");
		return v != NULL && *v != '\0' && std::strcmp(v, "0") != 0;
	}();
	return enabled;
}

#define SYNTH_LOG(...)                                       \
	do {                                                     \
		if (debugEnabled()) {                                \
			std::fprintf(stderr, "[semlink-synthetic] ");    \
			std::fprintf(stderr, __VA_ARGS__);               \
			std::fprintf(stderr, "\n");                      \
		}                                                    \
	} while (0)

template <typename T>
OniStatus getValue(const T& value, void* data, int* pDataSize)
{
	if (data == NULL || pDataSize == NULL || *pDataSize < (int)sizeof(T))
	{
		return ONI_STATUS_BAD_PARAMETER;
	}
	std::memcpy(data, &value, sizeof(T));
	*pDataSize = sizeof(T);
	return ONI_STATUS_OK;
}

// OpenNI code is not consistent about int vs. OniBool vs. float sizes; accept
// exactly-sized values only, which is what OpenNI itself passes.
template <typename T>
bool readValue(const void* data, int dataSize, T* out)
{
	if (data == NULL || dataSize != (int)sizeof(T))
	{
		return false;
	}
	std::memcpy(out, data, sizeof(T));
	return true;
}

class SyntheticDevice;

class SyntheticStream : public oni::driver::StreamBase
{
public:
	SyntheticStream(OniSensorType type, const OniVideoMode& mode, SyntheticDevice* device)
		: m_type(type), m_mode(mode), m_device(device), m_running(false), m_frameIndex(0)
	{
		std::memset(&m_cropping, 0, sizeof(m_cropping));
		m_cropping.enabled = FALSE;
		m_cropping.width = kWidth;
		m_cropping.height = kHeight;
	}

	~SyntheticStream() { stop(); }

	OniStatus start() override
	{
		std::lock_guard<std::mutex> guard(m_threadLock);
		if (m_running.load())
		{
			return ONI_STATUS_OK;
		}
		m_frameIndex = 0;
		m_running.store(true);
		m_thread = std::thread(&SyntheticStream::run, this);
		SYNTH_LOG("%s stream started", typeName());
		return ONI_STATUS_OK;
	}

	void stop() override
	{
		std::lock_guard<std::mutex> guard(m_threadLock);
		m_running.store(false);
		if (m_thread.joinable())
		{
			m_thread.join();
			SYNTH_LOG("%s stream stopped after frame %d", typeName(), m_frameIndex);
		}
	}

	int getRequiredFrameSize() override { return kWidth * kHeight * bytesPerPixel(); }

	OniBool isPropertySupported(int propertyId) override
	{
		switch (propertyId)
		{
		case ONI_STREAM_PROPERTY_VIDEO_MODE:
		case ONI_STREAM_PROPERTY_CROPPING:
		case ONI_STREAM_PROPERTY_STRIDE:
		case ONI_STREAM_PROPERTY_HORIZONTAL_FOV:
		case ONI_STREAM_PROPERTY_VERTICAL_FOV:
		case ONI_STREAM_PROPERTY_MIRRORING:
			return TRUE;
		case ONI_STREAM_PROPERTY_MAX_VALUE:
		case ONI_STREAM_PROPERTY_MIN_VALUE:
			return m_type == ONI_SENSOR_DEPTH;
		default:
			return FALSE;
		}
	}

	OniStatus getProperty(int propertyId, void* data, int* pDataSize) override
	{
		OniStatus rc;
		switch (propertyId)
		{
		case ONI_STREAM_PROPERTY_VIDEO_MODE:
			rc = getValue(m_mode, data, pDataSize);
			break;
		case ONI_STREAM_PROPERTY_CROPPING:
		{
			std::lock_guard<std::mutex> guard(m_propLock);
			rc = getValue(m_cropping, data, pDataSize);
			break;
		}
		case ONI_STREAM_PROPERTY_STRIDE:
			rc = getValue<int>(kWidth * bytesPerPixel(), data, pDataSize);
			break;
		case ONI_STREAM_PROPERTY_HORIZONTAL_FOV:
			rc = getValue<float>(kHorizontalFov, data, pDataSize);
			break;
		case ONI_STREAM_PROPERTY_VERTICAL_FOV:
			rc = getValue<float>(kVerticalFov, data, pDataSize);
			break;
		case ONI_STREAM_PROPERTY_MIRRORING:
			rc = getValue<OniBool>(FALSE, data, pDataSize);
			break;
		case ONI_STREAM_PROPERTY_MAX_VALUE:
			rc = m_type == ONI_SENSOR_DEPTH ? getValue<int>(kMaxDepth, data, pDataSize) : ONI_STATUS_NOT_SUPPORTED;
			break;
		case ONI_STREAM_PROPERTY_MIN_VALUE:
			rc = m_type == ONI_SENSOR_DEPTH ? getValue<int>(0, data, pDataSize) : ONI_STATUS_NOT_SUPPORTED;
			break;
		default:
			rc = ONI_STATUS_NOT_SUPPORTED;
			break;
		}
		SYNTH_LOG("%s getProperty(%d) -> %d", typeName(), propertyId, (int)rc);
		return rc;
	}

	OniStatus setProperty(int propertyId, const void* data, int dataSize) override
	{
		OniStatus rc = ONI_STATUS_NOT_SUPPORTED;
		switch (propertyId)
		{
		case ONI_STREAM_PROPERTY_VIDEO_MODE:
		{
			OniVideoMode mode;
			if (!readValue(data, dataSize, &mode))
			{
				rc = ONI_STATUS_BAD_PARAMETER;
			}
			else if (mode.pixelFormat == m_mode.pixelFormat && mode.resolutionX == m_mode.resolutionX &&
			         mode.resolutionY == m_mode.resolutionY && mode.fps == m_mode.fps)
			{
				rc = ONI_STATUS_OK;
			}
			else
			{
				rc = ONI_STATUS_NOT_SUPPORTED;
			}
			break;
		}
		case ONI_STREAM_PROPERTY_CROPPING:
		{
			// Accepted, but frames are always delivered uncropped (and report
			// cropping as disabled).
			OniCropping cropping;
			rc = readValue(data, dataSize, &cropping) ? ONI_STATUS_OK : ONI_STATUS_BAD_PARAMETER;
			break;
		}
		case ONI_STREAM_PROPERTY_MIRRORING:
		{
			OniBool mirror;
			if (!readValue(data, dataSize, &mirror))
			{
				rc = ONI_STATUS_BAD_PARAMETER;
			}
			else
			{
				rc = mirror ? ONI_STATUS_NOT_SUPPORTED : ONI_STATUS_OK;
			}
			break;
		}
		default:
			break;
		}
		SYNTH_LOG("%s setProperty(%d, size %d) -> %d", typeName(), propertyId, dataSize, (int)rc);
		return rc;
	}

	OniStatus convertDepthToColorCoordinates(StreamBase* /*colorStream*/, int depthX, int depthY,
	                                         OniDepthPixel /*depthZ*/, int* pColorX, int* pColorY) override
	{
		// Depth and colour share one synthetic pixel grid.
		if (pColorX == NULL || pColorY == NULL)
		{
			return ONI_STATUS_BAD_PARAMETER;
		}
		*pColorX = depthX;
		*pColorY = depthY;
		return ONI_STATUS_OK;
	}

private:
	int bytesPerPixel() const { return m_type == ONI_SENSOR_DEPTH ? 2 : 3; }
	const char* typeName() const { return m_type == ONI_SENSOR_DEPTH ? "depth" : "color"; }

	void fill(OniFrame* frame, int k)
	{
		if (m_type == ONI_SENSOR_COLOR)
		{
			OniRGB888Pixel* px = static_cast<OniRGB888Pixel*>(frame->data);
			const uint8_t b = (uint8_t)((k * 10) % 256);
			for (int y = 0; y < kHeight; ++y)
			{
				const uint8_t g = (uint8_t)((y + 2 * k) % 256);
				for (int x = 0; x < kWidth; ++x, ++px)
				{
					px->r = (uint8_t)((x + k) % 256);
					px->g = g;
					px->b = b;
				}
			}
		}
		else
		{
			OniDepthPixel* px = static_cast<OniDepthPixel*>(frame->data);
			for (int y = 0; y < kHeight; ++y)
			{
				for (int x = 0; x < kWidth; ++x, ++px)
				{
					*px = ((x + y) % 17 == 0) ? 0 : (OniDepthPixel)(500 + 10 * k + x);
				}
			}
		}
	}

	void run();

	OniSensorType m_type;
	OniVideoMode m_mode;
	SyntheticDevice* m_device;
	OniCropping m_cropping;
	std::mutex m_propLock;
	std::mutex m_threadLock;
	std::thread m_thread;
	std::atomic<bool> m_running;
	int m_frameIndex;
};

class SyntheticDevice : public oni::driver::DeviceBase
{
public:
	SyntheticDevice() : m_registration(ONI_IMAGE_REGISTRATION_OFF), m_maxFrames(0)
	{
		m_colorMode.pixelFormat = ONI_PIXEL_FORMAT_RGB888;
		m_colorMode.resolutionX = kWidth;
		m_colorMode.resolutionY = kHeight;
		m_colorMode.fps = kFps;
		m_depthMode.pixelFormat = ONI_PIXEL_FORMAT_DEPTH_1_MM;
		m_depthMode.resolutionX = kWidth;
		m_depthMode.resolutionY = kHeight;
		m_depthMode.fps = kFps;

		m_sensors[0].sensorType = ONI_SENSOR_COLOR;
		m_sensors[0].numSupportedVideoModes = 1;
		m_sensors[0].pSupportedVideoModes = &m_colorMode;
		m_sensors[1].sensorType = ONI_SENSOR_DEPTH;
		m_sensors[1].numSupportedVideoModes = 1;
		m_sensors[1].pSupportedVideoModes = &m_depthMode;
	}

	OniStatus getSensorInfoList(OniSensorInfo** pSensorInfos, int* numSensors) override
	{
		*pSensorInfos = m_sensors;
		*numSensors = 2;
		return ONI_STATUS_OK;
	}

	oni::driver::StreamBase* createStream(OniSensorType type) override
	{
		SYNTH_LOG("createStream(%d)", (int)type);
		switch (type)
		{
		case ONI_SENSOR_COLOR:
			return new (std::nothrow) SyntheticStream(type, m_colorMode, this);
		case ONI_SENSOR_DEPTH:
			return new (std::nothrow) SyntheticStream(type, m_depthMode, this);
		default:
			return NULL;
		}
	}

	void destroyStream(oni::driver::StreamBase* stream) override { delete stream; }

	OniBool isPropertySupported(int propertyId) override
	{
		switch (propertyId)
		{
		case ONI_DEVICE_PROPERTY_IMAGE_REGISTRATION:
		case ONI_DEVICE_PROPERTY_DRIVER_VERSION:
		case ONI_DEVICE_PROPERTY_SERIAL_NUMBER:
		case SEMLINK_PROP_MAX_FRAMES:
			return TRUE;
		default:
			return FALSE;
		}
	}

	OniStatus getProperty(int propertyId, void* data, int* pDataSize) override
	{
		OniStatus rc;
		switch (propertyId)
		{
		case ONI_DEVICE_PROPERTY_IMAGE_REGISTRATION:
			rc = getValue<OniImageRegistrationMode>(m_registration.load(), data, pDataSize);
			break;
		case ONI_DEVICE_PROPERTY_DRIVER_VERSION:
		{
			OniVersion version = {0, 1, 0, 0};
			rc = getValue(version, data, pDataSize);
			break;
		}
		case ONI_DEVICE_PROPERTY_SERIAL_NUMBER:
		{
			static const char serial[] = "SEMLINK-SYNTH-0001";
			if (data == NULL || pDataSize == NULL || *pDataSize < (int)sizeof(serial))
			{
				rc = ONI_STATUS_BAD_PARAMETER;
			}
			else
			{
				std::memcpy(data, serial, sizeof(serial));
				*pDataSize = sizeof(serial);
				rc = ONI_STATUS_OK;
			}
			break;
		}
		case SEMLINK_PROP_MAX_FRAMES:
			rc = getValue<int>(m_maxFrames.load(), data, pDataSize);
			break;
		default:
			rc = ONI_STATUS_NOT_SUPPORTED;
			break;
		}
		SYNTH_LOG("device getProperty(%d) -> %d", propertyId, (int)rc);
		return rc;
	}

	OniStatus setProperty(int propertyId, const void* data, int dataSize) override
	{
		OniStatus rc = ONI_STATUS_NOT_SUPPORTED;
		switch (propertyId)
		{
		case ONI_DEVICE_PROPERTY_IMAGE_REGISTRATION:
		{
			OniImageRegistrationMode mode;
			if (!readValue(data, dataSize, &mode))
			{
				rc = ONI_STATUS_BAD_PARAMETER;
			}
			else if (isImageRegistrationModeSupported(mode))
			{
				m_registration.store(mode);
				rc = ONI_STATUS_OK;
			}
			break;
		}
		case SEMLINK_PROP_MAX_FRAMES:
		{
			int n;
			if (!readValue(data, dataSize, &n) || n < 0)
			{
				rc = ONI_STATUS_BAD_PARAMETER;
			}
			else
			{
				m_maxFrames.store(n);
				rc = ONI_STATUS_OK;
			}
			break;
		}
		default:
			break;
		}
		SYNTH_LOG("device setProperty(%d, size %d) -> %d", propertyId, dataSize, (int)rc);
		return rc;
	}

	OniBool isImageRegistrationModeSupported(OniImageRegistrationMode mode) override
	{
		return mode == ONI_IMAGE_REGISTRATION_OFF || mode == ONI_IMAGE_REGISTRATION_DEPTH_TO_COLOR;
	}

	int maxFrames() const { return m_maxFrames.load(); }

private:
	OniVideoMode m_colorMode;
	OniVideoMode m_depthMode;
	OniSensorInfo m_sensors[2];
	std::atomic<OniImageRegistrationMode> m_registration;
	std::atomic<int> m_maxFrames;
};

void SyntheticStream::run()
{
	using clock = std::chrono::steady_clock;
	const auto period = std::chrono::microseconds(kFramePeriodUs);
	auto next = clock::now();
	while (m_running.load())
	{
		const int limit = m_device->maxFrames();
		if (limit > 0 && m_frameIndex >= limit)
		{
			// Done: idle until stopped.
			std::this_thread::sleep_for(std::chrono::milliseconds(5));
			continue;
		}

		OniFrame* frame = getServices().acquireFrame();
		if (frame == NULL)
		{
			SYNTH_LOG("%s: acquireFrame() returned NULL", typeName());
			std::this_thread::sleep_for(std::chrono::milliseconds(5));
			continue;
		}
		const int k = ++m_frameIndex;
		fill(frame, k);
		frame->dataSize = getRequiredFrameSize();
		frame->sensorType = m_type;
		frame->timestamp = (uint64_t)k * kFramePeriodUs;
		frame->frameIndex = k;
		frame->width = kWidth;
		frame->height = kHeight;
		frame->videoMode = m_mode;
		frame->croppingEnabled = FALSE;
		frame->cropOriginX = 0;
		frame->cropOriginY = 0;
		frame->stride = kWidth * bytesPerPixel();
		raiseNewFrame(frame);
		getServices().releaseFrame(frame);

		next += period;
		const auto now = clock::now();
		if (next < now - period * 4)
		{
			next = now;  // far behind (e.g. debugger): don't burst
		}
		std::this_thread::sleep_until(next);
	}
}

class SyntheticDriver : public oni::driver::DriverBase
{
public:
	explicit SyntheticDriver(OniDriverServices* services) : DriverBase(services)
	{
		std::memset(&m_info, 0, sizeof(m_info));
		std::snprintf(m_info.uri, sizeof(m_info.uri), "%s", kUri);
		std::snprintf(m_info.vendor, sizeof(m_info.vendor), "%s", kVendor);
		std::snprintf(m_info.name, sizeof(m_info.name), "%s", kName);
		m_info.usbVendorId = 0;
		m_info.usbProductId = 0;
	}

	OniStatus initialize(oni::driver::DeviceConnectedCallback connected,
	                     oni::driver::DeviceDisconnectedCallback disconnected,
	                     oni::driver::DeviceStateChangedCallback stateChanged, void* cookie) override
	{
		OniStatus rc = DriverBase::initialize(connected, disconnected, stateChanged, cookie);
		if (rc != ONI_STATUS_OK)
		{
			return rc;
		}
		SYNTH_LOG("driver initialized, announcing %s", kUri);
		deviceConnected(&m_info);
		return ONI_STATUS_OK;
	}

	OniStatus tryDevice(const char* uri) override
	{
		return (uri != NULL && std::strcmp(uri, kUri) == 0) ? ONI_STATUS_OK : ONI_STATUS_ERROR;
	}

	oni::driver::DeviceBase* deviceOpen(const char* uri, const char* /*mode*/) override
	{
		if (uri == NULL || std::strcmp(uri, kUri) != 0)
		{
			return NULL;
		}
		SYNTH_LOG("deviceOpen(%s)", uri);
		return new (std::nothrow) SyntheticDevice();
	}

	void deviceClose(oni::driver::DeviceBase* device) override
	{
		SYNTH_LOG("deviceClose");
		delete device;
	}

	void shutdown() override {}

private:
	OniDeviceInfo m_info;
};

}  // namespace

ONI_EXPORT_DRIVER(SyntheticDriver)
