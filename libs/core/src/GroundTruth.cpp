#include <dekf/core/GroundTruth.h>
#include <dekf/core/Json.h>
#include <mrpt/system/filesystem.h>

#include <algorithm>
#include <cmath>
#include <fstream>
#include <sstream>
#include <stdexcept>

namespace dekf::core
{
Eigen::Vector3d LandmarkTruth::at(double t) const
{
    if (segments.empty()) return Eigen::Vector3d::Constant(std::nan(""));
    Eigen::Vector3d p = segments.front().second;
    for (const auto& [t0, q] : segments)
        if (t0 <= t) p = q;
    return p;
}

std::string stripExtension(const std::string& path)
{
    const auto slash = path.find_last_of('/');
    const auto dot = path.find_last_of('.');
    if (dot == std::string::npos || (slash != std::string::npos && dot < slash)) return path;
    return path.substr(0, dot);
}

namespace
{
/// True when the first line of `path` is exactly `header` (other tools write files with the
/// same names but other columns, e.g. object moves of the RGB-D simulator).
bool hasHeader(const std::string& path, const std::string& header)
{
    std::ifstream f(path);
    std::string first;
    return f && std::getline(f, first) && first == header;
}

std::vector<std::vector<double>> readCsvNumbers(const std::string& path, size_t cols)
{
    std::ifstream f(path);
    if (!f) throw std::runtime_error("cannot read '" + path + "'");
    std::vector<std::vector<double>> rows;
    std::string line;
    size_t n = 0;
    while (std::getline(f, line))
    {
        ++n;
        if (n == 1 || line.empty() || line[0] == '#') continue;  // header
        std::replace(line.begin(), line.end(), ',', ' ');
        std::istringstream in(line);
        std::vector<double> r(cols);
        for (auto& v : r)
            if (!(in >> v) || !std::isfinite(v))
                throw std::runtime_error(path + ":" + std::to_string(n) + ": expected " +
                                         std::to_string(cols) + " finite numbers");
        rows.push_back(r);
    }
    return rows;
}

/// A landmark ID read as a number: an integer that converts exactly (|id| <= 2^53; found by
/// scripts/fuzz.sh: 7.8e118 converted to int64 is undefined behaviour).
LandmarkId landmarkId(double v, const std::string& path, size_t row)
{
    if (!(std::abs(v) <= 9007199254740992.0) || v != std::floor(v))
    {
        char b[64];
        std::snprintf(b, sizeof(b), "%.17g", v);
        throw std::runtime_error(path + ": data row " + std::to_string(row + 1) + ": landmark id " +
                                 b + " is not an integer of at most 2^53");
    }
    return static_cast<LandmarkId>(v);
}

std::vector<std::vector<double>> readSpaceMatrix(const std::string& path, size_t min_cols)
{
    std::ifstream f(path);
    if (!f) throw std::runtime_error("cannot read '" + path + "'");
    std::vector<std::vector<double>> rows;
    std::string line;
    size_t n = 0;
    while (std::getline(f, line))
    {
        ++n;
        const auto p = line.find_first_not_of(" \t\r");
        if (p == std::string::npos || line[p] == '%' || line[p] == '#') continue;
        std::istringstream in(line);
        std::vector<double> r;
        double v;
        while (in >> v) r.push_back(v);
        if (r.size() < min_cols)
            throw std::runtime_error(path + ":" + std::to_string(n) + ": expected at least " +
                                     std::to_string(min_cols) + " numbers");
        rows.push_back(r);
    }
    return rows;
}
}  // namespace

std::optional<GroundTruth> GroundTruth::loadBeside(const std::string& rawlog)
{
    GroundTruth gt;
    const std::string stem = stripExtension(rawlog);
    if (mrpt::system::fileExists(stem + ".gt.tum"))
    {
        gt.robot = readTum(stem + ".gt.tum");
        gt.origin = stem + ".gt.*";
        if (hasHeader(stem + ".gt_landmarks.csv", "id,t_from,x,y,z"))
        {
            const std::string lm_path = stem + ".gt_landmarks.csv";
            const auto lm_rows = readCsvNumbers(lm_path, 5);
            for (size_t k = 0; k < lm_rows.size(); ++k)
            {
                const auto& r = lm_rows[k];
                const LandmarkId id = landmarkId(r[0], lm_path, k);
                auto& lt = gt.landmarks[id];
                lt.id = id;
                lt.segments.emplace_back(r[1], Eigen::Vector3d(r[2], r[3], r[4]));
            }
            for (auto& [id, lt] : gt.landmarks)
                std::sort(lt.segments.begin(), lt.segments.end(),
                          [](const auto& a, const auto& b) { return a.first < b.first; });
        }
        if (hasHeader(stem + ".gt_moves.csv", "time,id,from_x,from_y,from_z,to_x,to_y,to_z"))
        {
            const std::string mv_path = stem + ".gt_moves.csv";
            const auto mv_rows = readCsvNumbers(mv_path, 8);
            for (size_t k = 0; k < mv_rows.size(); ++k)
            {
                const auto& r = mv_rows[k];
                MoveTruth m;
                m.t = r[0];
                m.id = landmarkId(r[1], mv_path, k);
                m.from = Eigen::Vector3d(r[2], r[3], r[4]);
                m.to = Eigen::Vector3d(r[5], r[6], r[7]);
                gt.moves.push_back(m);
            }
        }
        return gt;
    }
    // MRPT simul-landmarks: "<rawlog>_ground_truth.txt" and "..._robot_path.txt".
    const std::string lm = rawlog + "_ground_truth.txt";
    const std::string path = rawlog + "_ground_truth_robot_path.txt";
    if (mrpt::system::fileExists(path))
    {
        gt.origin = path;
        gt.indexed = true;
        const auto rows = readSpaceMatrix(path, 6);
        for (size_t i = 0; i < rows.size(); ++i)
        {
            // One row per step; matched to the estimate by step index (indexed = true).
            StampedPose s = planarPose(static_cast<double>(i), rows[i][0], rows[i][1], rows[i][3]);
            s.p.z() = rows[i][2];
            gt.robot.push_back(s);
        }
        if (mrpt::system::fileExists(lm))
        {
            // CLandmarksMap::saveToTextFile: "x y z <type> <n> <...> ID", the ID last.
            const auto lm_rows = readSpaceMatrix(lm, 4);
            for (size_t k = 0; k < lm_rows.size(); ++k)
            {
                const auto& r = lm_rows[k];
                LandmarkTruth t;
                t.id = landmarkId(r.back(), lm, k);
                t.segments.emplace_back(0.0, Eigen::Vector3d(r[0], r[1], r[2]));
                gt.landmarks[t.id] = t;
            }
        }
        return gt;
    }
    return std::nullopt;
}

void GroundTruth::writeBeside(const std::string& rawlog) const
{
    const std::string stem = stripExtension(rawlog);
    writeTum(stem + ".gt.tum", robot);
    {
        std::ostringstream f;
        f << "id,t_from,x,y,z\n";
        char b[160];
        for (const auto& [id, lt] : landmarks)
            for (const auto& [t0, p] : lt.segments)
            {
                std::snprintf(b, sizeof(b), "%lld,%.6f,%.6f,%.6f,%.6f\n",
                              static_cast<long long>(id), t0, p.x(), p.y(), p.z());
                f << b;
            }
        writeFileAtomic(stem + ".gt_landmarks.csv", f.str());
    }
    {
        std::ostringstream f;
        f << "time,id,from_x,from_y,from_z,to_x,to_y,to_z\n";
        char b[256];
        for (const auto& m : moves)
        {
            std::snprintf(b, sizeof(b), "%.6f,%lld,%.6f,%.6f,%.6f,%.6f,%.6f,%.6f\n", m.t,
                          static_cast<long long>(m.id), m.from.x(), m.from.y(), m.from.z(),
                          m.to.x(), m.to.y(), m.to.z());
            f << b;
        }
        writeFileAtomic(stem + ".gt_moves.csv", f.str());
    }
}

std::optional<MoveTruth> GroundTruth::moveOf(LandmarkId id) const
{
    for (const auto& m : moves)
        if (m.id == id) return m;
    return std::nullopt;
}

}  // namespace dekf::core
