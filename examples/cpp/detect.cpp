// Detects cars in a binary PPM (P6) frame through anchordist's C API from C++: the detector in a
// unique_ptr, the pixels in a vector. Built by CI through CMake (examples/cmake).
//   detect-cpp MODEL.adw FRAME.ppm FX FY CX CY
#include <anchordist.h>

#include <cstdio>
#include <fstream>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

int main(int argc, char** argv) try {
  if (argc < 7) throw std::runtime_error("usage: detect-cpp MODEL.adw FRAME.ppm FX FY CX CY");
  if (ad_abi_version() != AD_ABI_VERSION) throw std::runtime_error("library of another ABI");
  AdDetector* raw = nullptr;
  if (ad_detector_from_file(argv[1], 1, &raw) != AD_STATUS_OK) throw std::runtime_error(ad_last_error_message());
  std::unique_ptr<AdDetector, decltype(&ad_detector_free)> detector(raw, ad_detector_free);
  std::ifstream ppm(argv[2], std::ios::binary);
  std::string magic;
  uint32_t width = 0, height = 0, max = 0;
  if (!(ppm >> magic >> width >> height >> max) || magic != "P6" || max != 255 || ppm.get() == EOF)
    throw std::runtime_error(std::string(argv[2]) + ": not an 8-bit binary PPM");
  std::vector<uint8_t> pixels(size_t(width) * height * 3);
  if (!ppm.read(reinterpret_cast<char*>(pixels.data()), std::streamsize(pixels.size())))
    throw std::runtime_error(std::string(argv[2]) + ": truncated");
  AdImage image{pixels.data(), pixels.size(), width, height, size_t(width) * 3, AD_PIXEL_FORMAT_RGB8};
  AdIntrinsics camera{std::stod(argv[3]), std::stod(argv[4]), std::stod(argv[5]), std::stod(argv[6])};
  std::vector<AdDetection> found(64);
  size_t count = 0;
  AdStatus s = ad_detector_detect(detector.get(), &image, &camera, found.data(), found.size(), &count);
  if (s != AD_STATUS_OK && s != AD_STATUS_BUFFER_TOO_SMALL) throw std::runtime_error(ad_last_error_message());
  for (size_t i = 0; i < count && i < found.size(); ++i) {
    const char* name = "";
    ad_detector_class_name(detector.get(), found[i].class_id, &name);
    std::printf("%s %.2f: %.1f m at (%.2f, %.2f, %.2f)\n", name, found[i].score, found[i].distance,
                found[i].x, found[i].y, found[i].z);
  }
  return 0;
} catch (const std::exception& e) {
  std::fprintf(stderr, "%s\n", e.what());
  return 1;
}
