#include "OctoMapLayer.h"

#include <octomap/ColorOcTree.h>

#include <algorithm>
#include <cmath>
#include <fstream>
#include <limits>
#include <map>
#include <sstream>
#include <stdexcept>

namespace dekf::mapping::detail
{
namespace
{
/// The tree's nodes in OctoMap's binary encoding (what OcTree::writeBinaryData writes). Called
/// through writeBinaryNode because liboctomap's writeBinaryData, built with debug output on in
/// Debian 12, prints "Writing N nodes to output stream..." to stderr on every call.
void writeOctomapNodes(const octomap::OcTree& tree, std::ostream& s)
{
    if (tree.getRoot() != nullptr) tree.writeBinaryNode(s, tree.getRoot());
}

/// Bit i of a byte moved to bit 3 i.
struct SpreadTable
{
    uint32_t t[256];
    SpreadTable()
    {
        for (uint32_t b = 0; b < 256; ++b)
        {
            t[b] = 0;
            for (uint32_t i = 0; i < 8; ++i) t[b] |= ((b >> i) & 1u) << (3 * i);
        }
    }
};
const SpreadTable kSpread;

uint64_t spread16(octomap::key_type x)
{
    return uint64_t{kSpread.t[x & 0xffu]} | (uint64_t{kSpread.t[x >> 8]} << 24);
}

/// The cells of OcTreeBaseImpl::computeRayKeys(origin, end) as mortonCodes (OctoMapLayer.h), passed
/// to `emit` in its order: Amanatides and Woo's traversal with liboctomap's arithmetic (float
/// direction, double crossing distances, the stop when the next crossing lies beyond the ray's
/// length), so the cells are the same (StaticMapOctoMap.RayCodesAreTheCellsOfComputeRayKeys). No
/// key list in between, and each step changes one axis of the code. False when either point is
/// outside the tree, as computeRayKeys.
template <class Emit>
bool rayCodes(const octomap::OcTree& t, const octomap::point3d& origin, const octomap::point3d& end,
              Emit&& emit)
{
    octomap::OcTreeKey k, k_end;
    if (!t.coordToKeyChecked(origin, k) || !t.coordToKeyChecked(end, k_end)) return false;
    if (k == k_end) return true;
    // mortonCode(k) per axis: a step re-spreads one of them.
    uint64_t axis[3] = {spread16(k[0]), spread16(k[1]) << 1, spread16(k[2]) << 2};
    emit(axis[0] | axis[1] | axis[2]);
    octomap::point3d dir = end - origin;
    const float length = static_cast<float>(dir.norm());
    dir /= length;
    const double res = t.getResolution();
    int step[3];
    double t_max[3], t_delta[3];
    for (int i = 0; i < 3; ++i)
    {
        step[i] = dir(i) > 0.0 ? 1 : (dir(i) < 0.0 ? -1 : 0);
        if (step[i] == 0)
        {
            t_max[i] = t_delta[i] = std::numeric_limits<double>::max();
            continue;
        }
        double border = t.keyToCoord(k[i]);
        border += static_cast<float>(step[i] * res * 0.5);
        t_max[i] = (border - origin(i)) / dir(i);
        t_delta[i] = res / std::fabs(static_cast<double>(dir(i)));
    }
    while (true)
    {
        const int d =
            t_max[0] < t_max[1] ? (t_max[0] < t_max[2] ? 0 : 2) : (t_max[1] < t_max[2] ? 1 : 2);
        k[d] = static_cast<octomap::key_type>(k[d] + step[d]);
        t_max[d] += t_delta[d];
        if (k == k_end) return true;
        if (std::min(std::min(t_max[0], t_max[1]), t_max[2]) > length) return true;
        axis[d] = spread16(k[d]) << d;
        emit(axis[0] | axis[1] | axis[2]);
    }
}

/// OccupancyOcTreeBase::updateNode(key, update, lazy_eval = true) for many distinct keys in one
/// descent: the keys sorted by mortonCode share the path down to their common subtree. Each
/// cell gets what updateNode gives it: the early abort of a cell (or of a pruned node above it)
/// already clamped in the update's direction, the expansion of a pruned node, the creation of
/// missing children, the clamped log-odds update of the leaf. The updates of distinct cells do
/// not depend on their order, so the tree is the one of updateNode called key by key.
struct BatchUpdate
{
    octomap::OcTree& t;
    float update;
    float lo, hi;
    unsigned depth_max;
    bool aborts(float v) const { return (update >= 0 && v >= hi) || (update <= 0 && v <= lo); }
    void run(octomap::OcTreeNode* node, bool just_created, const uint64_t* b, const uint64_t* e,
             unsigned depth) const
    {
        if (depth == depth_max)
        {
            if (!aborts(node->getLogOdds())) t.updateNodeLogOdds(node, update);
            return;
        }
        if (!t.nodeHasChildren(node) && !just_created)
        {
            // A pruned node: OcTree::search gives it for every key below, so all of them abort
            // together or the first one expands it.
            if (aborts(node->getLogOdds())) return;
            t.expandNode(node);
        }
        const unsigned shift = 3 * (depth_max - 1 - depth);
        while (b != e)
        {
            const auto pos = static_cast<unsigned>((*b >> shift) & 7u);
            const uint64_t* g = b;
            while (g != e && ((*g >> shift) & 7u) == pos) ++g;
            bool created = false;
            if (!t.nodeChildExists(node, pos))
            {
                t.createNodeChild(node, pos);
                created = true;
            }
            run(t.getNodeChild(node, pos), created, b, g, depth + 1);
            b = g;
        }
    }
};

/// The key of a mortonCode.
octomap::OcTreeKey keyOfCode(uint64_t code)
{
    octomap::OcTreeKey k(0, 0, 0);
    for (int d = 0; d < 16; ++d)
    {
        const auto pos = static_cast<unsigned>((code >> (3 * d)) & 7u);
        k.k[0] = static_cast<octomap::key_type>(k.k[0] | ((pos & 1u) << d));
        k.k[1] = static_cast<octomap::key_type>(k.k[1] | (((pos >> 1) & 1u) << d));
        k.k[2] = static_cast<octomap::key_type>(k.k[2] | (((pos >> 2) & 1u) << d));
    }
    return k;
}

/// Sorts the 48-bit codes and drops repeats: three passes of a 16-bit radix sort (std::sort for
/// short lists); `tmp` and `count` are scratch memory kept by the caller.
void sortUnique(std::vector<uint64_t>& v, std::vector<uint64_t>& tmp, std::vector<uint32_t>& count)
{
    if (v.size() < 4096)
        std::sort(v.begin(), v.end());
    else
    {
        tmp.resize(v.size());
        count.resize(size_t{1} << 16);
        for (int shift = 0; shift < 48; shift += 16)
        {
            std::fill(count.begin(), count.end(), 0u);
            for (const uint64_t x : v) ++count[(x >> shift) & 0xffffu];
            uint32_t sum = 0;
            for (auto& c : count)
            {
                const uint32_t n = c;
                c = sum;
                sum += n;
            }
            for (const uint64_t x : v) tmp[count[(x >> shift) & 0xffffu]++] = x;
            v.swap(tmp);
        }
    }
    v.erase(std::unique(v.begin(), v.end()), v.end());
}

/// Applies `update` (log-odds) to the cells of `codes` (sorted, distinct). With no root yet (the
/// first keyframe) the first cell goes through updateNode, which creates the root as liboctomap
/// does (the root is protected); the order of distinct cells does not matter.
void updateSortedCells(octomap::OcTree& t, const std::vector<uint64_t>& codes, float update)
{
    if (codes.empty()) return;
    const uint64_t* b = codes.data();
    if (t.getRoot() == nullptr) t.updateNode(keyOfCode(*b++), update, true);
    const BatchUpdate u{t, update, t.getClampingThresMinLog(), t.getClampingThresMaxLog(),
                        t.getTreeDepth()};
    u.run(t.getRoot(), false, b, codes.data() + codes.size(), 0);
}

/// OctoMap's first line of a binary file (a protected constant of the library's).
struct OctomapHeader : octomap::AbstractOccupancyOcTree
{
    static const std::string& text() { return binaryFileHeader; }
};
}  // namespace

/// OctoMap's binary header (format of AbstractOccupancyOcTree::writeBinaryConst: the file header
/// line, a comment, id, size, res, data) and the nodes.
void writeOctomapBinary(const octomap::OcTree& tree, std::ostream& s)
{
    s << OctomapHeader::text()
      << "\n# (feel free to add / change comments, but leave the first line as it is!)\n#\n";
    s << "id " << tree.getTreeType() << "\n";
    s << "size " << tree.size() << "\n";
    s << "res " << tree.getResolution() << "\n";
    s << "data\n";
    writeOctomapNodes(tree, s);
}

std::vector<uint64_t> rayCellCodes(const octomap::OcTree& tree, const octomap::point3d& origin,
                                   const octomap::point3d& end, bool* inside)
{
    std::vector<uint64_t> codes;
    const bool ok = rayCodes(tree, origin, end, [&](uint64_t c) { codes.push_back(c); });
    if (inside) *inside = ok;
    return codes;
}

uint64_t mortonCode(const octomap::OcTreeKey& k)
{
    return spread16(k.k[0]) | (spread16(k.k[1]) << 1) | (spread16(k.k[2]) << 2);
}

void updateCells(octomap::OcTree& tree, const std::vector<octomap::OcTreeKey>& keys, float update)
{
    std::vector<uint64_t> codes, tmp;
    std::vector<uint32_t> count;
    codes.reserve(keys.size());
    for (const auto& k : keys) codes.push_back(mortonCode(k));
    sortUnique(codes, tmp, count);
    updateSortedCells(tree, codes, update);
}

OctoMapLayer::OctoMapLayer(const StaticMapParams& params)
    : p(params), octree(std::make_unique<octomap::OcTree>(params.octomap_resolution_m))
{
}

void OctoMapLayer::insertRays(const octomap::Pointcloud& cloud, const octomap::point3d& origin)
{
    // The cells as tree paths (mortonCode), repeats included, then sorted and made distinct: no
    // set with a node per key. The updates of distinct cells do not depend on their order, so
    // the tree is the one of updateNode called cell by cell.
    std::vector<uint64_t>& occupied = occupied_codes;
    std::vector<uint64_t>& free_cells = free_codes;
    occupied.clear();
    free_cells.clear();
    // (coarse cell, point index, endpoint clipped at max_depth_m): one ray per coarse cell, to
    // its first endpoint in image order.
    std::vector<RayEnd>& ends = ray_ends;
    ends.clear();
    const double max_range = p.max_depth_m;
    const double coarse = p.octomap_resolution_m * p.octomap_ray_stride;
    for (size_t i = 0; i < cloud.size(); ++i)
    {
        octomap::point3d e = cloud[i];
        const octomap::point3d dir = e - origin;
        const double len = dir.norm();
        if (len > max_range)
            e = origin + dir * static_cast<float>(max_range / len);
        else
        {
            octomap::OcTreeKey k;
            if (octree->coordToKeyChecked(e, k)) occupied.push_back(mortonCode(k));
        }
        const uint64_t ck = packKey(static_cast<int64_t>(std::floor(e.x() / coarse)),
                                    static_cast<int64_t>(std::floor(e.y() / coarse)),
                                    static_cast<int64_t>(std::floor(e.z() / coarse)));
        ends.push_back({ck, static_cast<uint32_t>(i), e});
    }
    std::sort(ends.begin(), ends.end(),
              [](const RayEnd& a, const RayEnd& b)
              { return a.cell < b.cell || (a.cell == b.cell && a.index < b.index); });
    constexpr int kRecentBits = 15;
    constexpr uint64_t kEmpty = ~uint64_t(0);  // no 48-bit code
    recent_free.assign(size_t{1} << kRecentBits, kEmpty);
    auto push_free = [&](uint64_t c)
    {
        uint64_t& slot = recent_free[(c * 0x9E3779B97F4A7C15ull) >> (64 - kRecentBits)];
        if (slot == c) return;
        slot = c;
        free_cells.push_back(c);
    };
    for (size_t j = 0; j < ends.size(); ++j)
    {
        if (j > 0 && ends[j].cell == ends[j - 1].cell) continue;  // not the cell's first
        rayCodes(*octree, origin, ends[j].end, push_free);
    }
    sortUnique(occupied, sort_tmp, sort_count);
    sortUnique(free_cells, sort_tmp, sort_count);
    // Free: the cells on rays that are no endpoint (both lists sorted).
    free_cells.erase(std::set_difference(free_cells.begin(), free_cells.end(), occupied.begin(),
                                         occupied.end(), free_cells.begin()),
                     free_cells.end());
    updateSortedCells(*octree, free_cells, octree->getProbMissLog());
    updateSortedCells(*octree, occupied, octree->getProbHitLog());
}

void OctoMapLayer::prune()
{
    octree->updateInnerOccupancy();
    octree->prune();
}

void OctoMapLayer::releaseCells(const std::vector<Eigen::Vector3f>& removed, const VoxelMap& voxels,
                                const SeedBall& ball)
{
    // The removed voxels' cells become free unless a remaining voxel of the grown region's
    // extent (a candidate that was not taken) has its centroid inside.
    std::map<octomap::OcTreeKey, bool,
             bool (*)(const octomap::OcTreeKey&, const octomap::OcTreeKey&)>
        cells([](const octomap::OcTreeKey& a, const octomap::OcTreeKey& b)
              { return std::lexicographical_compare(&a.k[0], &a.k[3], &b.k[0], &b.k[3]); });
    for (const auto& c : removed)
    {
        octomap::OcTreeKey ok;
        if (octree->coordToKeyChecked(octomap::point3d(c.x(), c.y(), c.z()), ok)) cells[ok] = true;
    }
    const double res = octree->getResolution();
    const double inv = 1.0 / p.voxel_size_m;
    for (auto& kv : cells)
    {
        // the voxels that may hold a centroid in this cell (one voxel of margin for rounding)
        const octomap::point3d ctr = octree->keyToCoord(kv.first);
        int64_t lo[3], hi[3];
        for (int a = 0; a < 3; ++a)
        {
            lo[a] = static_cast<int64_t>(std::floor((ctr(a) - 0.5 * res) * inv)) - 1;
            hi[a] = static_cast<int64_t>(std::floor((ctr(a) + 0.5 * res) * inv)) + 1;
        }
        for (int64_t z = lo[2]; z <= hi[2] && kv.second; ++z)
            for (int64_t y = lo[1]; y <= hi[1] && kv.second; ++y)
                for (int64_t x = lo[0]; x <= hi[0] && kv.second; ++x)
                {
                    const Voxel* v = voxels.find(packKey(x, y, z));
                    if (v == nullptr) continue;
                    const Eigen::Vector3f c = v->centroid();
                    if (!ball.contains(c)) continue;
                    octomap::OcTreeKey ok;
                    if (octree->coordToKeyChecked(octomap::point3d(c.x(), c.y(), c.z()), ok) &&
                        ok == kv.first)
                        kv.second = false;
                }
    }
    // Free, but not confidently free: the removal is no observation of empty space, so it gives
    // no appeared evidence (the surface still there) and no vanished drop; rays through the cell
    // make it confidently free when it is empty.
    const float removed_logodds =
        octomap::logodds(std::min(0.45, p.appear_free_max_probability + 0.07));
    for (const auto& kv : cells)
        if (kv.second) octree->setNodeValue(kv.first, removed_logodds, true);
}

void OctoMapLayer::writeBt(const std::string& path) const
{
    std::ofstream f(path, std::ios::binary);
    writeOctomapBinary(*octree, f);
    f.close();
    if (!f) throw std::runtime_error("cannot write '" + path + "' (OctoMap)");
}

void OctoMapLayer::writeOt(const std::string& path, const core::MapPoints& points) const
{
    // The colour tree: the maximum-likelihood occupancy of the OcTree (occupied and free),
    // coloured by the voxel map's points.
    octomap::ColorOcTree ct(p.octomap_resolution_m);
    std::stringstream ss;
    writeOctomapNodes(*octree, ss);
    ct.readBinaryData(ss);
    for (size_t i = 0; i < points.xyz.size(); ++i)
    {
        const auto& q = points.xyz[i];
        const auto& c = points.bgr[i];
        octomap::OcTreeKey k;
        if (!ct.coordToKeyChecked(octomap::point3d(q.x(), q.y(), q.z()), k)) continue;
        auto* node = ct.search(k);
        if (node && ct.isNodeOccupied(node)) ct.integrateNodeColor(k, c[2], c[1], c[0]);
    }
    ct.updateInnerOccupancy();
    if (!ct.write(path)) throw std::runtime_error("cannot write '" + path + "' (OctoMap)");
}
}  // namespace dekf::mapping::detail
