// Helper for bench/kfslam/compare.sh: MRPT 2.5.8's kf-slam writes no file with the landmark
// estimates (its slam_state_*.m loses x: MATLAB_plotCovariance2D in 2.5.8 stores the y ellipse
// in X), so we read them back from kf-slam's own final 3D scene, plus the IDs from the rawlog.
//
//   kfslam_dump scene FILE.3Dscene  -> "slam_index x y"  (CEllipsoid2D named by landmark index)
//   kfslam_dump ids   FILE.rawlog   -> "sf_index obs_index landmark_id"  (every CSensoryFrame)
#include <mrpt/io/CFileGZInputStream.h>
#include <mrpt/obs/CObservationBearingRange.h>
#include <mrpt/obs/CSensoryFrame.h>
#include <mrpt/opengl/CEllipsoid2D.h>
#include <mrpt/opengl/COpenGLScene.h>
#include <mrpt/opengl/CSetOfObjects.h>
#include <mrpt/serialization/CArchive.h>

#include <cstdio>
#include <cstring>
#include <string>

using namespace mrpt;

static bool all_digits(const std::string& s)
{
	if (s.empty()) return false;
	for (char c : s)
		if (c < '0' || c > '9') return false;
	return true;
}

static void visit(const opengl::CRenderizable::Ptr& o)
{
	if (!o) return;
	if (auto e = std::dynamic_pointer_cast<opengl::CEllipsoid2D>(o))
	{
		if (all_digits(e->getName()))
			std::printf("%s %.9f %.9f\n", e->getName().c_str(), e->getPoseX(), e->getPoseY());
		return;
	}
	if (auto s = std::dynamic_pointer_cast<opengl::CSetOfObjects>(o))
		for (const auto& c : *s) visit(c);
}

int main(int argc, char** argv)
{
	if (argc != 3 || (std::strcmp(argv[1], "scene") && std::strcmp(argv[1], "ids")))
	{
		std::fprintf(stderr, "usage: %s scene FILE.3Dscene | ids FILE.rawlog\n", argv[0]);
		return 2;
	}
	try
	{
		io::CFileGZInputStream f(argv[2]);
		auto arch = serialization::archiveFrom(f);
		if (!std::strcmp(argv[1], "scene"))
		{
			opengl::COpenGLScene scene;
			arch >> scene;
			for (const auto& o : *scene.getViewport("main")) visit(o);
			return 0;
		}
		size_t sf = 0;
		for (;;)
		{
			serialization::CSerializable::Ptr obj;
			try
			{
				arch >> obj;
			}
			catch (const serialization::CExceptionEOF&)
			{
				break;
			}
			auto SF = std::dynamic_pointer_cast<obs::CSensoryFrame>(obj);
			if (!SF) continue;
			if (auto o = SF->getObservationByClass<obs::CObservationBearingRange>())
				for (size_t i = 0; i < o->sensedData.size(); i++)
					std::printf("%zu %zu %d\n", sf, i, static_cast<int>(o->sensedData[i].landmarkID));
			sf++;
		}
	}
	catch (const std::exception& e)
	{
		std::fprintf(stderr, "kfslam_dump: %s\n", e.what());
		return 1;
	}
	return 0;
}
