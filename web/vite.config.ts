// Vite builds the console into web/dist, which the server serves; tests are Vitest in test/.
import { defineConfig } from "vitest/config";

export default defineConfig({
  base: "./",
  build: { outDir: "dist", emptyOutDir: true, chunkSizeWarningLimit: 1000 },
  test: { include: ["test/**/*.test.ts"], environment: "node" },
});
