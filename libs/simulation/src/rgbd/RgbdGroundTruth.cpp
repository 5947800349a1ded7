#include <dekf/simulation/rgbd/RgbdGroundTruth.h>
#include <dekf/simulation/rgbd/RgbdSimulator.h>

#include <cmath>
#include <cstdlib>
#include <fstream>
#include <sstream>
#include <stdexcept>

namespace dekf::sim
{
namespace
{
/// CSV rows after the header, each split at commas; throws naming the file and line when a row
/// does not have `columns` cells.
std::vector<std::vector<std::string>> readRows(const std::string& path, size_t columns)
{
    std::ifstream f(path);
    if (!f) throw std::runtime_error("cannot read ground truth '" + path + "'");
    std::vector<std::vector<std::string>> rows;
    std::string line;
    std::getline(f, line);  // header
    size_t n = 1;
    while (std::getline(f, line))
    {
        ++n;
        if (line.empty()) continue;
        std::vector<std::string> cells;
        std::stringstream ss(line);
        std::string c;
        while (std::getline(ss, c, ',')) cells.push_back(c);
        if (!line.empty() && line.back() == ',') cells.emplace_back();
        if (cells.size() != columns)
            throw std::runtime_error(path + ":" + std::to_string(n) + ": expected " +
                                     std::to_string(columns) + " columns, got " +
                                     std::to_string(cells.size()));
        rows.push_back(std::move(cells));
    }
    return rows;
}

double num(const std::string& s, const std::string& path)
{
    char* end = nullptr;
    const double v = std::strtod(s.c_str(), &end);
    if (s.empty() || *end != '\0') throw std::runtime_error(path + ": not a number: '" + s + "'");
    return v;
}
}  // namespace

std::vector<Eigen::Vector3d> GtObjectBox::corners() const
{
    const double c = std::cos(yaw_deg * M_PI / 180), s = std::sin(yaw_deg * M_PI / 180);
    std::vector<Eigen::Vector3d> out;
    for (int k = 0; k < 8; ++k)
    {
        const double lx = ((k & 1) ? 0.5 : -0.5) * size_x_m, ly = ((k & 2) ? 0.5 : -0.5) * size_y_m;
        const double lz = (k & 4) ? size_z_m : 0.0;
        out.emplace_back(x_m + c * lx - s * ly, y_m + s * lx + c * ly, base_z_m + lz);
    }
    return out;
}

bool GtObjectBox::contains(const Eigen::Vector3d& p, double margin_m) const
{
    const double c = std::cos(yaw_deg * M_PI / 180), s = std::sin(yaw_deg * M_PI / 180);
    const double dx = p.x() - x_m, dy = p.y() - y_m;
    const double lx = c * dx + s * dy, ly = -s * dx + c * dy, lz = p.z() - base_z_m;
    return std::abs(lx) <= 0.5 * size_x_m + margin_m && std::abs(ly) <= 0.5 * size_y_m + margin_m &&
           lz >= -margin_m && lz <= size_z_m + margin_m;
}

RgbdGroundTruth RgbdGroundTruth::load(const std::string& rawlog_path)
{
    const auto P = RgbdOutputPaths::fromRawlog(rawlog_path);
    RgbdGroundTruth gt;
    gt.robot = core::readTum(P.gt_tum);
    gt.camera = core::readTum(P.gt_camera_tum);
    for (const auto& r : readRows(P.gt_objects_csv, 13))
    {
        GtObjectBox b;
        const auto& f = P.gt_objects_csv;
        b.time_s = num(r[0], f);
        b.frame = static_cast<size_t>(num(r[1], f));
        b.object_id = static_cast<uint16_t>(num(r[2], f));
        b.name = r[3];
        b.shape = r[4];
        b.present = r[5] == "1";
        b.x_m = num(r[6], f);
        b.y_m = num(r[7], f);
        b.base_z_m = num(r[8], f);
        b.yaw_deg = num(r[9], f);
        b.size_x_m = num(r[10], f);
        b.size_y_m = num(r[11], f);
        b.size_z_m = num(r[12], f);
        gt.objects.push_back(b);
    }
    for (const auto& r : readRows(P.gt_moves_csv, 14))
    {
        GtMove m;
        const auto& f = P.gt_moves_csv;
        m.time_s = num(r[0], f);
        m.frame = static_cast<size_t>(num(r[1], f));
        m.event = r[2];
        m.object_id = static_cast<uint16_t>(num(r[3], f));
        m.name = r[4];
        m.action = r[5];
        for (size_t i = 0; i < 4; ++i)
        {
            m.from[i] = num(r[6 + i], f);
            m.to[i] = num(r[10 + i], f);
        }
        gt.moves.push_back(m);
    }
    for (const auto& r : readRows(P.gt_frames_csv, 3))
        gt.frames.push_back(GtFrame{static_cast<size_t>(num(r[0], P.gt_frames_csv)),
                                    num(r[1], P.gt_frames_csv), r[2]});
    for (const auto& r : readRows(P.gt_label_ids_csv, 3))
        gt.label_names[static_cast<uint16_t>(num(r[0], P.gt_label_ids_csv))] = r[1];
    if (gt.robot.size() != gt.frames.size() || gt.camera.size() != gt.frames.size())
        throw std::runtime_error("ground truth of '" + rawlog_path +
                                 "': " + std::to_string(gt.robot.size()) + " robot poses, " +
                                 std::to_string(gt.camera.size()) + " camera poses, " +
                                 std::to_string(gt.frames.size()) + " frames");
    return gt;
}

std::vector<GtObjectBox> RgbdGroundTruth::objectsAt(double t_s) const
{
    std::map<uint16_t, GtObjectBox> latest;
    for (const auto& b : objects)
        if (b.time_s <= t_s) latest[b.object_id] = b;
    std::vector<GtObjectBox> out;
    for (auto& [id, b] : latest) out.push_back(b);
    return out;
}
}  // namespace dekf::sim
