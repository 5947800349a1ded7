#include <dekf/frontend/RawlogReader.h>
#include <mrpt/serialization/CArchive.h>
#include <mrpt/system/filesystem.h>

namespace dekf::frontend
{
/// Forwards reads and counts the bytes, to tell a clean end of file (no byte of the next
/// record read) from a truncated record.
class RawlogReader::CountingStream : public mrpt::io::CStream
{
   public:
    explicit CountingStream(mrpt::io::CStream& s) : s_(s) {}
    size_t Read(void* buf, size_t n) override
    {
        const size_t r = s_.Read(buf, n);
        count_ += r;
        return r;
    }
    size_t Write(const void*, size_t) override { return 0; }
    uint64_t Seek(int64_t, CStream::TSeekOrigin) override { return 0; }
    uint64_t getTotalBytesCount() const override { return s_.getTotalBytesCount(); }
    uint64_t getPosition() const override { return s_.getPosition(); }
    uint64_t count() const { return count_; }

   private:
    mrpt::io::CStream& s_;
    uint64_t count_ = 0;
};

RawlogReader::~RawlogReader() = default;

RawlogReader::RawlogReader(const std::string& path) : path_(path)
{
    if (!mrpt::system::fileExists(path)) throw RawlogError("rawlog '" + path + "' does not exist");
    in_ = std::make_unique<mrpt::io::CFileGZInputStream>();
    if (!in_->open(path)) throw RawlogError("cannot open rawlog '" + path + "'");
    size_ = mrpt::system::getFileSize(path);
    counting_ = std::make_unique<CountingStream>(*in_);
}

std::string RawlogReader::where() const
{
    return path_ + " record " + std::to_string(record());
}

double RawlogReader::fractionRead()
{
    if (size_ == 0) return 1.0;
    return std::min(1.0, static_cast<double>(in_->getPosition()) / size_);
}

mrpt::serialization::CSerializable::Ptr RawlogReader::next()
{
    const size_t rec = record_++;
    const uint64_t before = counting_->count();
    try
    {
        auto obj = mrpt::serialization::archiveFrom(*counting_).ReadObject();
        if (!obj)
            throw RawlogError(path_ + " record " + std::to_string(rec) +
                              ": empty (null) object in rawlog");
        return obj;
    }
    catch (const RawlogError&)
    {
        throw;
    }
    catch (const mrpt::serialization::CExceptionEOF&)
    {
        if (counting_->count() == before)
        {
            --record_;
            return nullptr;  // clean end of file
        }
        throw RawlogError(path_ + " record " + std::to_string(rec) +
                          ": truncated (file ends inside the record)");
    }
    catch (const std::exception& e)
    {
        std::string msg = e.what();
        // MRPT exception texts carry a long backtrace; keep the first line.
        if (const auto nl = msg.find('\n'); nl != std::string::npos) msg = msg.substr(0, nl);
        throw RawlogError(path_ + " record " + std::to_string(rec) +
                          ": corrupt or truncated record (" + msg + ")");
    }
}

}  // namespace dekf::frontend
