"""The renderer's GLSL programs: one-pass colour, instance ids and planar depth.

Vertex attributes come from one interleaved float32 buffer of :data:`STRIDE` floats per
vertex (see :mod:`synthgaze.render.vertices`): position and normal in the OpenGL camera
frame (eye at the origin, looking down -z), linear albedo, material (roughness,
metallic), texture coordinates, instance id. Programs are assembled from the pieces
below for the Renderer's shading mode (:data:`SHADERS`), with ``TEXTURED`` defined for
textured draws. :mod:`synthgaze.render.shading` holds NumPy versions of the lighting,
exposure and tone curve, for callers and tests.
"""

from __future__ import annotations

MAX_LIGHTS = 16  # lights per frame the shader takes
STRIDE = 14  # floats per vertex: position 3, normal 3, albedo 3, material 2, uv 2, instance 1

GLSL_VERSION = "#version 330 core\n"
_GLSL_ATTRIBUTES = """
layout(location = 0) in vec3 position;  // OpenGL camera frame, metres
layout(location = 1) in vec3 normal;    // OpenGL camera frame, unit
layout(location = 2) in vec3 albedo;    // linear RGB
layout(location = 3) in vec2 material;  // roughness, metallic
layout(location = 4) in vec2 texcoord;
layout(location = 5) in float instance; // integer-valued
uniform mat4 P;
out float v_depth;
flat out int v_instance;
"""
_GLSL_SHADE = """
#define MAX_LIGHTS {max_lights}
uniform int n_lights;
uniform vec4 light_position[MAX_LIGHTS];  // w = 1: position; w = 0: unit direction towards the light
uniform vec3 light_radiance[MAX_LIGHTS];  // colour * intensity / pi
uniform vec3 light_axis[MAX_LIGHTS];      // unit direction a spot light shines along
uniform vec2 light_cone[MAX_LIGHTS];      // spot cone: scale, offset (other lights: 0, 1)
uniform vec3 ambient;
uniform float max_shininess;

// Light leaving surface point p (unit normal n, camera frame) towards the camera, split into
// `diffuse` (to multiply the albedo by; ambient included) and `specular` (to add), linear RGB.
void shade(vec3 p, vec3 n, vec3 base, vec2 material, out vec3 diffuse, out vec3 specular) {
    vec3 v = normalize(-p);
    float roughness = clamp(material.x, 0.04, 1.0);
    float metallic = clamp(material.y, 0.0, 1.0);
    float r2 = roughness * roughness;  // microfacet width
    // Blinn-Phong exponent of the same lobe width, normalised to conserve energy.
    float shininess = clamp(2.0 / (r2 * r2) - 2.0, 1.0, max_shininess);
    float norm = (shininess + 8.0) / 8.0;  // (s + 8) / (8 pi); the 1 / pi is in light_radiance
    vec3 f0 = mix(vec3(0.04), base, metallic);
    vec3 direct = vec3(0.0);
    specular = vec3(0.0);
    for (int i = 0; i < n_lights; ++i) {
        vec3 l = light_position[i].xyz;
        float attenuation = 1.0;
        if (light_position[i].w != 0.0) {
            vec3 d = l - p;
            float d2 = max(dot(d, d), 1e-4);
            l = d * inversesqrt(d2);
            float cone = clamp(dot(light_axis[i], -l) * light_cone[i].x + light_cone[i].y, 0.0, 1.0);
            attenuation = cone * cone / d2;
        }
        vec3 e = (attenuation * max(dot(n, l), 0.0)) * light_radiance[i];
        vec3 h = normalize(l + v);
        float c = 1.0 - max(dot(v, h), 0.0);
        float c2 = c * c;
        vec3 fresnel = f0 + (1.0 - f0) * (c2 * c2 * c);  // Schlick
        direct += e;
        specular += e * fresnel * (norm * pow(max(dot(n, h), 0.0), shininess));
    }
    diffuse = ambient + (1.0 - metallic) * direct;
}
""".replace("{max_lights}", str(MAX_LIGHTS))
_GLSL_OUTPUT = """
uniform float exposure;
layout(location = 0) out vec4 out_color;  // linear; the sRGB framebuffer encodes it
layout(location = 1) out int out_instance;
layout(location = 2) out float out_depth;
vec3 tone_map(vec3 x) {  // Narkowicz (2015), a fit of the ACES filmic curve
    return clamp((x * (2.51 * x + 0.03)) / (x * (2.43 * x + 0.59) + 0.14), 0.0, 1.0);
}
"""
# shading="vertex": light evaluated at the vertices (big triangles are tessellated to keep
# it close to per-pixel), interpolated; the fragment shader only tone maps.
_VS_VERTEX = _GLSL_ATTRIBUTES + _GLSL_SHADE + """
#ifdef TEXTURED
out vec3 v_diffuse;
out vec3 v_specular;
out vec3 v_albedo;
out vec2 v_uv;
#else
out vec3 v_color;
#endif
void main() {
    gl_Position = P * vec4(position, 1.0);
    v_depth = -position.z;  // planar depth
    v_instance = int(instance);
    vec3 diffuse, specular;
    shade(position, normalize(normal), albedo, material, diffuse, specular);
#ifdef TEXTURED
    v_diffuse = diffuse;
    v_specular = specular;
    v_albedo = albedo;
    v_uv = texcoord;
#else
    v_color = albedo * diffuse + specular;
#endif
}
"""
_FS_VERTEX = _GLSL_OUTPUT + """
in float v_depth;
flat in int v_instance;
#ifdef TEXTURED
in vec3 v_diffuse;
in vec3 v_specular;
in vec3 v_albedo;
in vec2 v_uv;
uniform sampler2D base_texture;  // sRGB texture: sampled as linear
#else
in vec3 v_color;
#endif
void main() {
#ifdef TEXTURED
    vec3 color = v_albedo * texture(base_texture, v_uv).rgb * v_diffuse + v_specular;
#else
    vec3 color = v_color;
#endif
    out_color = vec4(tone_map(exposure * color), 1.0);
    out_instance = v_instance;
    out_depth = v_depth;
}
"""
# shading="fragment": light evaluated at every pixel.
_VS_FRAGMENT = _GLSL_ATTRIBUTES + """
out vec3 v_position;
out vec3 v_normal;
out vec3 v_albedo;
out vec2 v_uv;
flat out vec2 v_material;
void main() {
    gl_Position = P * vec4(position, 1.0);
    v_depth = -position.z;  // planar depth
    v_instance = int(instance);
    v_position = position;
    v_normal = normal;
    v_albedo = albedo;
    v_uv = texcoord;
    v_material = material;
}
"""
_FS_FRAGMENT = _GLSL_SHADE + _GLSL_OUTPUT + """
in float v_depth;
flat in int v_instance;
in vec3 v_position;
in vec3 v_normal;
in vec3 v_albedo;
in vec2 v_uv;
flat in vec2 v_material;
#ifdef TEXTURED
uniform sampler2D base_texture;  // sRGB texture: sampled as linear
#endif
void main() {
    vec3 base = v_albedo;
#ifdef TEXTURED
    base *= texture(base_texture, v_uv).rgb;
#endif
    vec3 diffuse, specular;
    shade(v_position, normalize(v_normal), base, v_material, diffuse, specular);
    out_color = vec4(tone_map(exposure * (base * diffuse + specular)), 1.0);
    out_instance = v_instance;
    out_depth = v_depth;
}
"""
# Ids and depth only (the label pass of antialiased rendering).
_VS_LABEL = """
layout(location = 0) in vec3 position;
layout(location = 5) in float instance;
uniform mat4 P;
out float v_depth;
flat out int v_instance;
void main() {
    gl_Position = P * vec4(position, 1.0);
    v_depth = -position.z;
    v_instance = int(instance);
}
"""
_FS_LABEL = """
in float v_depth;
flat in int v_instance;
layout(location = 1) out int out_instance;
layout(location = 2) out float out_depth;
void main() {
    out_instance = v_instance;
    out_depth = v_depth;
}
"""
SHADERS = {"vertex": (_VS_VERTEX, _FS_VERTEX), "fragment": (_VS_FRAGMENT, _FS_FRAGMENT),
            "label": (_VS_LABEL, _FS_LABEL)}
