// check_ot FILE.ot [X Y Z]...
//
// Reads an OctoMap .ot file through the library's factory
// (AbstractOcTree::read), asserts that it is a ColorOcTree and prints one JSON
// object: resolution, node / leaf / occupied-leaf counts, and for each query
// point the node that OcTree::search finds there (log-odds, occupancy, colour).
// Exit status 1 when the file cannot be read or holds another tree type.
#include <octomap/ColorOcTree.h>
#include <octomap/octomap.h>

#include <cstdio>
#include <cstdlib>
#include <memory>
#include <string>

using octomap::AbstractOcTree;
using octomap::ColorOcTree;
using octomap::point3d;

int main(int argc, char** argv) {
  if (argc < 2 || (argc - 2) % 3 != 0) {
    std::fprintf(stderr, "usage: %s FILE.ot [X Y Z]...\n", argv[0]);
    return 2;
  }
  std::unique_ptr<AbstractOcTree> tree(AbstractOcTree::read(argv[1]));
  if (!tree) {
    std::fprintf(stderr, "%s: liboctomap could not read the file\n", argv[1]);
    return 1;
  }
  auto* color = dynamic_cast<ColorOcTree*>(tree.get());
  if (color == nullptr) {
    std::fprintf(stderr, "%s: tree type %s, expected ColorOcTree\n", argv[1],
                 tree->getTreeType().c_str());
    return 1;
  }
  size_t leaves = 0;
  size_t occupied = 0;
  for (auto it = color->begin_leafs(), end = color->end_leafs(); it != end; ++it) {
    ++leaves;
    if (color->isNodeOccupied(*it)) ++occupied;
  }
  std::printf("{\"tree_type\":\"%s\",\"resolution\":%.17g,\"nodes\":%zu,\"leaves\":%zu,"
              "\"occupied_leaves\":%zu,\"queries\":[",
              color->getTreeType().c_str(), color->getResolution(), color->size(), leaves,
              occupied);
  for (int i = 2; i + 2 < argc; i += 3) {
    point3d p(std::strtof(argv[i], nullptr), std::strtof(argv[i + 1], nullptr),
              std::strtof(argv[i + 2], nullptr));
    if (i > 2) std::printf(",");
    std::printf("{\"x\":%.9g,\"y\":%.9g,\"z\":%.9g,", p.x(), p.y(), p.z());
    octomap::ColorOcTreeNode* node = color->search(p);
    if (node == nullptr) {
      std::printf("\"found\":false}");
      continue;
    }
    octomap::ColorOcTreeNode::Color c = node->getColor();
    std::printf("\"found\":true,\"log_odds\":%.9g,\"occupied\":%s,\"color\":[%u,%u,%u]}",
                node->getLogOdds(), color->isNodeOccupied(node) ? "true" : "false", c.r, c.g,
                c.b);
  }
  std::printf("]}\n");
  return 0;
}
