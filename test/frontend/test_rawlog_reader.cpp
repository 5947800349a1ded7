// Issue 15, item 1: the rawlog reader keeps the good part of a damaged file. Strict, a bad record
// throws naming it; otherwise reading goes on at the next readable record (or ends there) and
// the damage is listed with its record and byte offset.
#include <dekf/core/AllocationLimit.h>
#include <dekf/frontend/RawlogReader.h>
#include <gtest/gtest.h>
#include <mrpt/io/CFileGZOutputStream.h>
#include <mrpt/io/CFileOutputStream.h>
#include <mrpt/obs/CActionCollection.h>
#include <mrpt/obs/CActionRobotMovement2D.h>
#include <mrpt/obs/CObservationBearingRange.h>
#include <mrpt/obs/CSensoryFrame.h>
#include <mrpt/serialization/CArchive.h>
#include <sys/resource.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <iterator>
#include <string>
#include <vector>

namespace fs = std::filesystem;
using dekf::frontend::RawlogError;
using dekf::frontend::RawlogReader;

namespace
{
std::string dir()
{
    const std::string d =
        std::string(DEKF_BIN_DIR) + "/../test_out/rawlog_reader_" + std::to_string(::getpid());
    fs::create_directories(d);
    return d;
}

/// `n` (action collection, sensory frame) pairs, plain (not gz); the observation's range in
/// each frame is its index, so that a test can tell which frames were read.
std::string writeRawlog(const std::string& name, int n)
{
    const std::string path = dir() + "/" + name;
    mrpt::io::CFileOutputStream f(path);
    auto a = mrpt::serialization::archiveFrom(f);
    for (int i = 0; i < n; ++i)
    {
        mrpt::obs::CActionCollection acts;
        mrpt::obs::CActionRobotMovement2D mv;
        mv.computeFromOdometry(mrpt::poses::CPose2D(0.1, 0, 0),
                               mrpt::obs::CActionRobotMovement2D::TMotionModelOptions());
        const auto t = mrpt::Clock::fromDouble(1000.0 + 0.1 * i);  // fixed: same file every run
        mv.timestamp = t;
        acts.insert(mv);
        a << acts;
        mrpt::obs::CSensoryFrame sf;
        auto obs = mrpt::obs::CObservationBearingRange::Create();
        obs->sensedData.resize(1);
        obs->sensedData[0].range = static_cast<float>(i);
        obs->sensedData[0].landmarkID = i;
        obs->timestamp = t;
        sf.insert(obs);
        a << sf;
    }
    return path;
}

std::string readBytes(const std::string& path)
{
    std::ifstream f(path, std::ios::binary);
    return {std::istreambuf_iterator<char>(f), std::istreambuf_iterator<char>()};
}
void writeBytes(const std::string& path, const std::string& b)
{
    std::ofstream(path, std::ios::binary).write(b.data(), static_cast<std::streamsize>(b.size()));
}

/// Offset of the `k`-th (0-based) record header of class `cls` ("mrpt::obs::CSensoryFrame").
size_t headerOffset(const std::string& bytes, const std::string& cls, int k)
{
    const std::string h = std::string(1, static_cast<char>(0x80 | cls.size())) + cls;
    size_t at = std::string::npos;
    for (int i = 0; i <= k; ++i) at = bytes.find(h, at == std::string::npos ? 0 : at + 1);
    return at;
}

/// The ranges of the sensory frames read (their frame indices), and the reader's damage.
struct ReadAll
{
    std::vector<int> frames;
    size_t objects = 0;
    std::vector<dekf::core::InputDamage> damage;
};
ReadAll readAll(const std::string& path, bool strict)
{
    ReadAll r;
    RawlogReader reader(path, strict);
    while (auto obj = reader.next())
    {
        ++r.objects;
        if (auto sf = std::dynamic_pointer_cast<mrpt::obs::CSensoryFrame>(obj))
            for (const auto& o : *sf)
                if (auto br = std::dynamic_pointer_cast<mrpt::obs::CObservationBearingRange>(o))
                    r.frames.push_back(static_cast<int>(br->sensedData.at(0).range));
        if (auto br = std::dynamic_pointer_cast<mrpt::obs::CObservationBearingRange>(obj))
            r.frames.push_back(static_cast<int>(br->sensedData.at(0).range));
    }
    EXPECT_EQ(reader.next(), nullptr);  // stays at the end
    r.damage = reader.damage();
    return r;
}
}  // namespace

TEST(RawlogReader, WholeFileHasNoDamage)
{
    const auto r = readAll(writeRawlog("whole.rawlog", 20), false);
    EXPECT_EQ(r.objects, 40u);
    EXPECT_EQ(r.frames.size(), 20u);
    EXPECT_TRUE(r.damage.empty());
}

TEST(RawlogReader, TruncatedEndKeepsEveryRecordBeforeIt)
{
    const std::string src = writeRawlog("t_src.rawlog", 20);
    const std::string bytes = readBytes(src);
    // Cut 5 bytes into the 13th sensory frame (record 25).
    const size_t at = headerOffset(bytes, "mrpt::obs::CSensoryFrame", 12);
    ASSERT_NE(at, std::string::npos);
    const std::string cut = dir() + "/t_cut.rawlog";
    writeBytes(cut, bytes.substr(0, at + 5));

    const auto r = readAll(cut, false);
    ASSERT_EQ(r.frames.size(), 12u);
    for (int i = 0; i < 12; ++i) EXPECT_EQ(r.frames[i], i);
    ASSERT_EQ(r.damage.size(), 1u);
    EXPECT_EQ(r.damage[0].record, 25u);
    EXPECT_EQ(r.damage[0].byte_offset, at);
    EXPECT_FALSE(r.damage[0].resynchronised);
    EXPECT_NE(r.damage[0].what.find("truncated"), std::string::npos) << r.damage[0].what;

    try
    {
        readAll(cut, true);
        ADD_FAILURE() << "strict reading of a truncated file did not throw";
    }
    catch (const RawlogError& e)
    {
        EXPECT_NE(std::string(e.what()).find("t_cut.rawlog record 25: truncated"),
                  std::string::npos)
            << e.what();
    }
}

TEST(RawlogReader, CorruptRecordInTheMiddleIsSkipped)
{
    const std::string src = writeRawlog("m_src.rawlog", 20);
    std::string bytes = readBytes(src);
    // The 8th action collection's (record 14) header: the class name no longer resolves.
    const size_t at = headerOffset(bytes, "mrpt::obs::CActionCollection", 7);
    ASSERT_NE(at, std::string::npos);
    bytes[at + 1] = 'X';
    bytes[at + 12] = 'Q';
    const std::string bad = dir() + "/m_bad.rawlog";
    writeBytes(bad, bytes);

    const auto r = readAll(bad, false);
    // Every sensory frame is read; one action collection is lost.
    ASSERT_EQ(r.frames.size(), 20u);
    for (int i = 0; i < 20; ++i) EXPECT_EQ(r.frames[i], i);
    EXPECT_EQ(r.objects, 39u);
    ASSERT_GE(r.damage.size(), 1u);
    EXPECT_EQ(r.damage[0].record, 14u);
    EXPECT_EQ(r.damage[0].byte_offset, at);
    EXPECT_TRUE(r.damage[0].resynchronised);
    EXPECT_EQ(r.damage[0].bytes_skipped, headerOffset(bytes, "mrpt::obs::CSensoryFrame", 7) - at);
    EXPECT_NE(r.damage[0].what.find("corrupt record"), std::string::npos) << r.damage[0].what;
    EXPECT_THROW(readAll(bad, true), RawlogError);
}

TEST(RawlogReader, DamageInsideAFrameRecoversItsObservation)
{
    // The sensory frame's own header broken: its observation, itself a rawlog record, is read
    // on its own, and the frame's end flag is the second (1-byte) damage.
    const std::string src = writeRawlog("n_src.rawlog", 10);
    std::string bytes = readBytes(src);
    const size_t at = headerOffset(bytes, "mrpt::obs::CSensoryFrame", 4);
    bytes[at] = 0x18;  // old-format length byte: the next three bytes must be zero
    const std::string bad = dir() + "/n_bad.rawlog";
    writeBytes(bad, bytes);
    const auto r = readAll(bad, false);
    ASSERT_EQ(r.frames.size(), 10u);
    for (int i = 0; i < 10; ++i) EXPECT_EQ(r.frames[i], i);
    ASSERT_EQ(r.damage.size(), 2u);
    EXPECT_EQ(r.damage[0].record, 9u);
    EXPECT_TRUE(r.damage[0].resynchronised);
    EXPECT_TRUE(r.damage[1].resynchronised);
    EXPECT_EQ(r.damage[1].bytes_skipped, 1u);
}

TEST(RawlogReader, BrokenCompressedStreamEndsTheInputThere)
{
    const std::string src = writeRawlog("z_src.rawlog", 8000);
    const std::string gz = dir() + "/z.rawlog";
    {
        const std::string plain = readBytes(src);
        mrpt::io::CFileGZOutputStream out(gz);
        out.Write(plain.data(), plain.size());
    }
    std::string bytes = readBytes(gz);
    ASSERT_GT(bytes.size(), 2000u);
    for (size_t i = bytes.size() / 3; i < bytes.size() / 3 + 4; ++i) bytes[i] ^= 0x5A;
    const std::string bad = dir() + "/z_bad.rawlog";
    writeBytes(bad, bytes);
    const auto r = readAll(bad, false);
    std::string all;
    for (const auto& d : r.damage) all += std::to_string(d.record) + ": " + d.what + "\n";
    SCOPED_TRACE(all);
    EXPECT_GT(r.frames.size(), 50u);
    EXPECT_LT(r.frames.size(), 8000u);
    ASSERT_GE(r.damage.size(), 1u);
    // However the damage shows first, the input ends there: zlib stops it (data check or
    // error), or the garbage decoded on has no record start.
    EXPECT_FALSE(r.damage.back().resynchronised);
    EXPECT_TRUE(r.damage.back().what.find("zlib") != std::string::npos ||
                r.damage.back().what.find("no record found") != std::string::npos);
    // Reading deflate output past the flip gives garbage: no field of it is allowed above the
    // reader's allocation cap (measured without the cap: 20 GiB and 250 s on another flip).
    // Under AddressSanitizer the cap does not hold (its operator new replaces dekf's): 1.4 GiB.
#if !defined(__SANITIZE_ADDRESS__)
    struct rusage ru
    {
    };
    ASSERT_EQ(getrusage(RUSAGE_SELF, &ru), 0);
    EXPECT_LT(ru.ru_maxrss / 1024, 1024) << "peak RSS [MiB]";
#endif
}

TEST(RawlogReader, NoReadableRecordThrowsNamingRecordZero)
{
    const std::string g = dir() + "/garbage.rawlog";
    std::string bytes;
    for (int i = 0; i < 5000; ++i) bytes += static_cast<char>((i * 7919) % 251);
    writeBytes(g, bytes);
    try
    {
        readAll(g, false);
        ADD_FAILURE() << "a file with no readable record did not throw";
    }
    catch (const RawlogError& e)
    {
        EXPECT_NE(std::string(e.what()).find("garbage.rawlog record 0"), std::string::npos)
            << e.what();
        EXPECT_NE(std::string(e.what()).find("no readable record"), std::string::npos) << e.what();
    }
}

// Findings of scripts/fuzz.sh, kept as regression inputs (test/frontend/fuzz_regressions/).
TEST(RawlogReader, FuzzFindingsReadWithoutHangOrBlowUp)
{
#if defined(__SANITIZE_ADDRESS__)
    GTEST_SKIP() << "AddressSanitizer's operator new replaces dekf's: the cap does not hold";
#endif
    ASSERT_TRUE(dekf::core::allocationCapInEffect()) << "dekf's operator new is not this process's";
    const std::string dir_in = std::string(DEKF_SOURCE_DIR) + "/test/frontend/fuzz_regressions";
    // rawlog_timeout_10640c76 and _934cd447: garbage in which a CActionCollection header
    // repeats, whose count makes MRPT's deque allocate up to the record cap (1 GiB) in 512-byte
    // pieces, about 3 s per candidate: 55 s in all when every candidate was decoded twice; 8 s
    // (and 12.7 s) once a candidate that fails in the child is not decoded again and 4 over the
    // cap end the search; 1.3 s (2.5 s) since each allocation counts as at least 4 KiB.
    // rawlog_timeout_0fcb149b: corrupt string lengths of up to 256 MiB, one per record tried;
    // MRPT alone zeroes 1.8 GiB in 4.5 s on it. In a plain file a field may not ask for more
    // than 64 times the bytes left (at least 16 MiB: RawlogReader::allocationCap).
    // rawlog_slow_bf3996b6: a 20 kB gz file that libFuzzer reported as slow (19 s under UBSan
    // and coverage on a loaded machine; about 3.5 s per read in a Release build under load).
    // Kept so that it stays bounded. Analysed: 161 damaged places (the same corrupt record
    // copied by deflate), each found again by resynchronisation: 224 candidates, each decoded
    // first in a forked copy (about 5 ms each); 1.3 s on a quiet machine.
    // rawlog_slow_0c478e30: a 20 kB gz file, 30 s under the fuzzer, 11.5 s in a Release build
    // on a quiet machine: one damaged place after 8 records, and all 64 candidates fail in the
    // copy after allocating within the cap (about 180 ms each); the input ends there.
    const size_t refused0 = dekf::core::allocationsRefused();
    size_t inputs = 0;
    for (const auto& e : fs::directory_iterator(dir_in))
    {
        ++inputs;
        SCOPED_TRACE(e.path().string());
        for (const bool strict : {true, false})
        {
            try
            {
                RawlogReader r(e.path().string(), strict);
                while (r.next())
                {
                }
            }
            catch (const RawlogError&)
            {
            }
        }
    }
    EXPECT_GE(inputs, 1u);
    EXPECT_GT(dekf::core::allocationsRefused(), refused0);  // the cap is this process's new
    // Peak RSS of this test alone (ctest runs each test in its own process): no allocation of
    // the 256 MiB cap of a gz file was made.
    struct rusage ru
    {
    };
    ASSERT_EQ(getrusage(RUSAGE_SELF, &ru), 0);
    EXPECT_LT(ru.ru_maxrss / 1024, 192) << "peak RSS [MiB]";
}

// Found by scripts/fuzz.sh (0c478e30, 11.5 s): after one bad place of a gz file, every one of the
// 64 candidates failed in its copy after allocating within the cap. What the candidates of one
// place allocate in all is bounded by what one record may (kMaxCandidateBytes): the search ends
// after a few of them, and the input there, as after 64 candidates.
TEST(RawlogReader, CandidatesOfOneBadPlaceShareOneAllocationBudget)
{
#if defined(__SANITIZE_ADDRESS__)
    GTEST_SKIP() << "AddressSanitizer's operator new replaces dekf's: nothing is charged";
#endif
    ASSERT_TRUE(dekf::core::allocationCapInEffect());
    const auto r = readAll(std::string(DEKF_SOURCE_DIR) +
                               "/test/frontend/fuzz_regressions/rawlog_slow_0c478e30.rawlog",
                           false);
    ASSERT_EQ(r.damage.size(), 1u);
    EXPECT_EQ(r.damage[0].record, 8u);
    EXPECT_FALSE(r.damage[0].resynchronised);
    EXPECT_NE(r.damage[0].what.find("MiB in all while decoded, above 1024 MiB for one bad place"),
              std::string::npos)
        << r.damage[0].what;
}

// Found by scripts/fuzz.sh: an action collection whose CActionRobotMovement2D makes MRPT's
// deserialiser read through a null pointer (SIGSEGV: dekf-slam crashed on this 4 kB file). The
// reader recovers from the fault: alone, the file has no readable record (an error naming
// record 0); after good records, they are kept and the input ends at it.
TEST(RawlogReader, NullPointerReadInsideMrptIsACorruptRecordNotACrash)
{
    const std::string crash = std::string(DEKF_SOURCE_DIR) +
                              "/test/frontend/fuzz_regressions/rawlog_crash_507bed45.rawlog";
    for (const bool strict : {true, false})
    {
        try
        {
            readAll(crash, strict);
            ADD_FAILURE() << "the file read without error";
        }
        catch (const RawlogError& e)
        {
            const std::string m = e.what();
            EXPECT_NE(m.find("record 0: corrupt record (MRPT's deserialiser read through a null "
                             "pointer on it)"),
                      std::string::npos)
                << m;
        }
    }
    const std::string both = dir() + "/good_then_crash.rawlog";
    writeBytes(both, readBytes(writeRawlog("good.rawlog", 10)) + readBytes(crash));
    const auto r = readAll(both, false);
    EXPECT_EQ(r.frames.size(), 10u);
    ASSERT_EQ(r.damage.size(), 1u);
    EXPECT_EQ(r.damage[0].record, 20u);
    EXPECT_FALSE(r.damage[0].resynchronised);
    EXPECT_NE(r.damage[0].what.find("null pointer"), std::string::npos) << r.damage[0].what;
    EXPECT_NE(r.damage[0].what.find("the input ends here"), std::string::npos) << r.damage[0].what;
    // The caps are back after the jump out of MRPT: none is left on this thread.
    EXPECT_EQ(dekf::core::allocationLimit(), 0u);
}

// A resynchronisation candidate is decoded first in a forked copy (tryInChildProcess). A
// candidate on which MRPT's deserialiser faults (the record of 507bed45, behind a bad record)
// is not a record start: reading goes on to the good records after it, and this process has
// not faulted (the records after the fault are decoded).
TEST(RawlogReader, CandidateOnWhichMrptFaultsIsSkippedAndReadingGoesOn)
{
    const std::string crash =
        readBytes(std::string(DEKF_SOURCE_DIR) +
                  "/test/frontend/fuzz_regressions/rawlog_crash_507bed45.rawlog");
    const std::string good = readBytes(writeRawlog("good_for_skip.rawlog", 10));
    const std::string garbage("\x01\x02\x03\x04", 4);
    const std::string f = dir() + "/good_garbage_crash_good.rawlog";
    writeBytes(f, good + garbage + crash + good);
    const auto r = readAll(f, false);
    // The fuzzed file holds more records after its first (some decode, some are damaged): what
    // matters is that the faulting record is passed over and the good frames after it are read.
    EXPECT_GE(r.frames.size(), 20u);
    ASSERT_GE(r.damage.size(), 1u);
    EXPECT_EQ(r.damage[0].record, 20u);
    EXPECT_EQ(r.damage[0].byte_offset, good.size());
    EXPECT_TRUE(r.damage[0].resynchronised) << r.damage[0].what;
    // Not the faulting record right after the garbage: a later place.
    EXPECT_GT(r.damage[0].bytes_skipped, garbage.size());
    for (const auto& d : r.damage)
    {
        EXPECT_TRUE(d.resynchronised) << d.what;
        EXPECT_EQ(d.what.find("null pointer"), std::string::npos) << d.what;
        EXPECT_EQ(d.what.find("the input ends here"), std::string::npos) << d.what;
    }
}

// Found by scripts/fuzz.sh (UBSan): a CActionRobotMovement2D whose hasEncodersInfo holds the
// byte 18. MRPT reads a bool as a raw byte, and the odometry converter's use of that bool was
// undefined behaviour. The reader now checks the bool members that the frontends read: the
// record is corrupt, named with the member and the byte.
TEST(RawlogReader, BoolMemberHoldingAnotherByteIsACorruptRecord)
{
    const std::string bad = std::string(DEKF_SOURCE_DIR) +
                            "/test/frontend/fuzz_regressions/rawlog_crash_2d2fc6ea.rawlog";
    const std::string expected =
        "corrupt record (CActionRobotMovement2D.hasEncodersInfo holds the byte 18, not a bool)";
    try
    {
        readAll(bad, true);
        ADD_FAILURE() << "the file read without error in strict mode";
    }
    catch (const RawlogError& e)
    {
        EXPECT_NE(std::string(e.what()).find("record 0: " + expected), std::string::npos)
            << e.what();
    }
    try
    {
        const auto r = readAll(bad, false);
        ASSERT_FALSE(r.damage.empty());
        EXPECT_EQ(r.damage[0].record, 0u);
        EXPECT_NE(r.damage[0].what.find(expected), std::string::npos) << r.damage[0].what;
    }
    catch (const RawlogError& e)
    {
        // No readable record after it: the error names the same record and member.
        EXPECT_NE(std::string(e.what()).find(expected), std::string::npos) << e.what();
    }
}
