#version 330 core
// scenegen's colour shader, used by pyrender in place of its PBR mesh.frag.
// Lambert diffuse plus energy-normalised Blinn-Phong specular per point light,
// an ambient term, and gamma 2.2 out. On llvmpipe (Mesa on the CPU) it shades
// about twice as fast as the PBR shader, which dominates render time there.
// Uniform names follow what pyrender sets; anything it sets that is not
// declared here is ignored by pyrender. pyrender substitutes its defines by
// plain text, so only #ifdef works here (not "#if defined(...)").

struct PointLight {
    vec3 color;
    float intensity;
    vec3 position;
};

struct Material {
    vec4 base_color_factor;
    float metallic_factor;
    float roughness_factor;
#ifdef HAS_BASE_COLOR_TEX
    sampler2D base_color_texture;
#endif
};

in vec3 frag_position;
#ifdef NORMAL_LOC
in vec3 frag_normal;
#endif
#ifdef TEXCOORD_0_LOC
in vec2 uv_0;
#endif

uniform Material material;
uniform PointLight point_lights[MAX_POINT_LIGHTS];
uniform int n_point_lights;
uniform vec3 cam_pos;
uniform vec3 ambient_light;

out vec4 frag_color;

const float PI = 3.141592653589793;
const float F0_DIELECTRIC = 0.04;

vec3 to_linear(vec3 c) { return pow(c, vec3(2.2)); }

void main()
{
    vec4 base = material.base_color_factor;
#ifdef HAS_BASE_COLOR_TEX
#ifdef TEXCOORD_0_LOC
    vec4 tex = texture(material.base_color_texture, uv_0);
    base *= vec4(to_linear(tex.rgb), tex.a);
#endif
#endif
    float metallic = clamp(material.metallic_factor, 0.0, 1.0);
    float rough = clamp(material.roughness_factor, F0_DIELECTRIC, 1.0);
    vec3 v = normalize(cam_pos - frag_position);
#ifdef NORMAL_LOC
    vec3 n = normalize(frag_normal);
#else
    vec3 n = v;
#endif
    if (dot(n, v) < 0.0) n = -n;  // light back faces of double-sided parts like front faces

    vec3 diffuse = base.rgb * (1.0 - metallic) / PI;
    vec3 specular = mix(vec3(F0_DIELECTRIC), base.rgb, metallic);
    float alpha = rough * rough;
    float shininess = max(2.0 / (alpha * alpha) - 2.0, 1.0);  // Blinn-Phong exponent of a GGX roughness
    float spec_norm = (shininess + 8.0) / (8.0 * PI);

    vec3 color = base.rgb * ambient_light;
    for (int i = 0; i < n_point_lights; i++) {
        vec3 d = point_lights[i].position - frag_position;
        float dist2 = dot(d, d);
        vec3 l = d * inversesqrt(dist2);
        float nl = max(dot(n, l), 0.0);
        float nh = max(dot(n, normalize(l + v)), 0.0);
        vec3 radiance = point_lights[i].color * (point_lights[i].intensity / dist2);
        color += radiance * nl * (diffuse + specular * spec_norm * pow(nh, shininess));
    }
    frag_color = clamp(vec4(pow(color, vec3(1.0 / 2.2)), base.a), 0.0, 1.0);
}
