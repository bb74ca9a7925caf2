// Vite builds the console into web/dist, which the server serves; tests are Vitest in test/.
import { defineConfig } from "vitest/config";

export default defineConfig({
  base: "./",
  build: {
    outDir: "dist",
    emptyOutDir: true,
    chunkSizeWarningLimit: 1000,
    // @foxglove/ws-protocol's index also exports FoxgloveServer, whose module calls `debug` at
    // load; the console uses only FoxgloveClient, so unused modules of that package are dropped.
    rollupOptions: { treeshake: { moduleSideEffects: (id: string) => !id.includes("/@foxglove/ws-protocol/") } },
  },
  test: { include: ["test/**/*.test.ts"], environment: "node" },
});
