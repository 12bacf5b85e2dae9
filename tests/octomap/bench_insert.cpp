// bench_insert CLOUDS.bin RESOLUTION_M MAX_RANGE_M [--write-ot FILE]
//
// The OctoMap side of `semlink-cloud bench-octree`: reads the scans that the
// Rust bench wrote, then times OcTree::insertPointCloud(cloud, origin,
// max_range) per scan (lazy_eval = false, discretize = false: ray casting from
// the origin to every point, as OctoMap's default). Only the insertion calls
// are timed, not reading the file or building the octomap::Pointcloud.
// MAX_RANGE_M < 0 means no limit. Prints one JSON object.
//
// CLOUDS.bin, little-endian: magic "SLCLOUD1", u32 scan count, then per scan
// f32 origin x y z, u32 point count, f32 x y z per point (world frame).
#include <octomap/octomap.h>

#include <chrono>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <string>
#include <vector>

namespace {

bool read_u32(std::ifstream& in, uint32_t& v) {
  unsigned char b[4];
  if (!in.read(reinterpret_cast<char*>(b), 4)) return false;
  v = uint32_t(b[0]) | uint32_t(b[1]) << 8 | uint32_t(b[2]) << 16 | uint32_t(b[3]) << 24;
  return true;
}

bool read_f32(std::ifstream& in, float& v) {
  uint32_t bits;
  if (!read_u32(in, bits)) return false;
  std::memcpy(&v, &bits, 4);
  return true;
}

}  // namespace

int main(int argc, char** argv) {
  if (argc != 4 && !(argc == 6 && std::string(argv[4]) == "--write-ot")) {
    std::fprintf(stderr, "usage: %s CLOUDS.bin RESOLUTION_M MAX_RANGE_M [--write-ot FILE]\n",
                 argv[0]);
    return 2;
  }
  const double resolution = std::strtod(argv[2], nullptr);
  const double max_range = std::strtod(argv[3], nullptr);
  if (!(resolution > 0.0)) {
    std::fprintf(stderr, "bad resolution %s\n", argv[2]);
    return 2;
  }
  std::ifstream in(argv[1], std::ios::binary);
  char magic[8];
  uint32_t scans = 0;
  if (!in.read(magic, 8) || std::memcmp(magic, "SLCLOUD1", 8) != 0 || !read_u32(in, scans)) {
    std::fprintf(stderr, "%s: not a semlink cloud file (magic SLCLOUD1)\n", argv[1]);
    return 1;
  }
  std::vector<octomap::Pointcloud> clouds(scans);
  std::vector<octomap::point3d> origins(scans);
  size_t points = 0;
  for (uint32_t s = 0; s < scans; ++s) {
    float o[3];
    uint32_t n = 0;
    if (!read_f32(in, o[0]) || !read_f32(in, o[1]) || !read_f32(in, o[2]) || !read_u32(in, n)) {
      std::fprintf(stderr, "%s: truncated at scan %u\n", argv[1], s);
      return 1;
    }
    origins[s] = octomap::point3d(o[0], o[1], o[2]);
    clouds[s].reserve(n);
    for (uint32_t i = 0; i < n; ++i) {
      float p[3];
      if (!read_f32(in, p[0]) || !read_f32(in, p[1]) || !read_f32(in, p[2])) {
        std::fprintf(stderr, "%s: truncated in scan %u\n", argv[1], s);
        return 1;
      }
      clouds[s].push_back(p[0], p[1], p[2]);
    }
    points += n;
  }

  octomap::OcTree tree(resolution);
  const auto start = std::chrono::steady_clock::now();
  for (uint32_t s = 0; s < scans; ++s) {
    tree.insertPointCloud(clouds[s], origins[s], max_range, false, false);
  }
  const double seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();

  size_t leaves = 0;
  size_t occupied = 0;
  for (auto it = tree.begin_leafs(), end = tree.end_leafs(); it != end; ++it) {
    ++leaves;
    if (tree.isNodeOccupied(*it)) ++occupied;
  }
  if (argc == 6 && !tree.write(argv[5])) {
    std::fprintf(stderr, "could not write %s\n", argv[5]);
    return 1;
  }
#ifdef _OPENMP
  const bool openmp = true;
#else
  const bool openmp = false;
#endif
  std::printf("{\"seconds\":%.9g,\"scans\":%u,\"points\":%zu,\"points_per_s\":%.9g,"
              "\"memory_bytes\":%zu,\"nodes\":%zu,\"leaves\":%zu,\"occupied_leaves\":%zu,"
              "\"resolution\":%.17g,\"max_range_m\":%.17g,\"openmp\":%s}\n",
              seconds, scans, points, double(points) / seconds, tree.memoryUsage(), tree.size(),
              leaves, occupied, resolution, max_range, openmp ? "true" : "false");
  return 0;
}
