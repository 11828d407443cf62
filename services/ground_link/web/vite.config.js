// The page `gcs web` serves. `npm run build` writes dist/index.html, dist/app.js and
// dist/app.css with fixed names: the Rust binary embeds exactly these files
// (src/web.rs), and CI rebuilds them and fails when they differ from the committed ones.
import { defineConfig } from "vite";

export default defineConfig({
  base: "/",
  build: {
    outDir: "dist",
    emptyOutDir: true,
    modulePreload: false,
    cssCodeSplit: false,
    rollupOptions: {
      output: {
        entryFileNames: "app.js",
        chunkFileNames: "app-[name].js",
        assetFileNames: "app[extname]",
      },
    },
  },
});
