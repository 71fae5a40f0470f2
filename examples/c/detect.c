/* Detects cars in a binary PPM (P6) frame with anchordist's C API and prints each one's class,
 * score, box, distance (with its sigma when the model predicts one) and 3D position.
 *
 *   detect MODEL.adw FRAME.ppm FX FY CX CY [THREADS]
 *
 * Built and run by CI against the static library (see .ci/run):
 *   cc -O2 -Icapi/include examples/c/detect.c target/release/libanchordist_c.a \
 *      -lpthread -ldl -lm -o target/detect-c
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "anchordist.h"

/* Reads a P6 PPM with 8-bit samples; returns the pixels (RGB rows) or NULL. */
static unsigned char *read_ppm(const char *path, uint32_t *width, uint32_t *height) {
  FILE *f = fopen(path, "rb");
  if (!f) {
    perror(path);
    return NULL;
  }
  unsigned w = 0, h = 0, max = 0;
  if (fscanf(f, "P6 %u %u %u", &w, &h, &max) != 3 || max != 255 || w == 0 || h == 0 ||
      w > 16384 || h > 16384 || fgetc(f) == EOF) {
    fprintf(stderr, "%s: not an 8-bit binary PPM\n", path);
    fclose(f);
    return NULL;
  }
  size_t size = (size_t)w * h * 3;
  unsigned char *pixels = malloc(size);
  if (!pixels || fread(pixels, 1, size, f) != size) {
    fprintf(stderr, "%s: truncated\n", path);
    free(pixels);
    fclose(f);
    return NULL;
  }
  fclose(f);
  *width = w;
  *height = h;
  return pixels;
}

int main(int argc, char **argv) {
  if (argc < 7) {
    fprintf(stderr, "usage: %s MODEL.adw FRAME.ppm FX FY CX CY [THREADS]\n", argv[0]);
    return 2;
  }
  uint32_t threads = argc > 7 ? (uint32_t)atoi(argv[7]) : 1;
  AdDetector *detector = NULL;
  if (ad_detector_from_file(argv[1], threads, &detector) != AD_STATUS_OK) {
    fprintf(stderr, "loading %s: %s\n", argv[1], ad_last_error_message());
    return 1;
  }
  uint32_t width = 0, height = 0;
  unsigned char *pixels = read_ppm(argv[2], &width, &height);
  if (!pixels) {
    ad_detector_free(detector);
    return 1;
  }
  AdImage image = {pixels, (size_t)width * height * 3, width, height, (size_t)width * 3,
                   AD_PIXEL_FORMAT_RGB8};
  AdIntrinsics camera = {atof(argv[3]), atof(argv[4]), atof(argv[5]), atof(argv[6])};
  AdDetection found[64];
  size_t count = 0;
  AdStatus status = ad_detector_detect(detector, &image, &camera, found, 64, &count);
  if (status != AD_STATUS_OK && status != AD_STATUS_BUFFER_TOO_SMALL) {
    fprintf(stderr, "detecting: %s\n", ad_last_error_message());
    free(pixels);
    ad_detector_free(detector);
    return 1;
  }
  /* Bad arguments are answered, not crashed on. */
  AdImage bad = image;
  bad.stride = 1;
  if (ad_detector_detect(detector, &bad, &camera, found, 64, &count) != AD_STATUS_INVALID_ARGUMENT) {
    fprintf(stderr, "a stride below the width was not refused\n");
    return 1;
  }
  status = ad_detector_detect(detector, &image, &camera, found, 64, &count);
  printf("anchordist %s: %zu detections in %s (%ux%u)\n", ad_version(), count, argv[2], width,
         height);
  for (size_t i = 0; i < count && i < 64; i++) {
    const char *name = "?";
    ad_detector_class_name(detector, found[i].class_id, &name);
    printf("%s %.2f box [%.0f, %.0f, %.0f, %.0f] distance %.1f", name, found[i].score,
           found[i].left, found[i].top, found[i].right, found[i].bottom, found[i].distance);
    if (!isnan(found[i].distance_sigma)) {
      printf(" +- %.1f", found[i].distance_sigma);
    }
    printf(" m at x %.2f y %.2f z %.2f\n", found[i].x, found[i].y, found[i].z);
  }
  free(pixels);
  ad_detector_free(detector);
  return 0;
}
